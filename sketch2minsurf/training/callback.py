"""The Trainer callbacks: the stage's curves and S2MS statistics to its MLflow run, and its
progress on the terminal or in the log (:mod:`sketch2minsurf.progress`)."""

from __future__ import annotations

from transformers import TrainerCallback

from .tracking import _mlflow

__all__ = ["S2MSTrackingCallback", "S2MSProgressCallback"]


class S2MSTrackingCallback(TrainerCallback):
    """Logs the Trainer's curves and the S2MS statistics (mean Accuracy, factor, CE) to the active run."""

    def __init__(self, enabled: bool = True):
        self.enabled = enabled
        self.trainer = None
        self.history: list[dict[str, float]] = []

    def on_log(self, args, state, control, logs=None, **kwargs):
        if not self.enabled:
            return
        mlflow = _mlflow()
        metrics = {k: float(v) for k, v in (logs or {}).items() if isinstance(v, (int, float))}
        stats = getattr(self.trainer, "s2ms_stats", None) if self.trainer is not None else None
        if stats and stats["samples"]:
            metrics["accuracy"] = stats["accuracy"] / stats["samples"]
            metrics["s2ms_factor"] = stats["factor"] / stats["samples"]
            metrics["ce"] = stats["ce"] / max(1, stats["tokens"])
            self.trainer.s2ms_stats = None
        if metrics:
            mlflow.log_metrics(metrics, step=int(state.global_step))
            self.history.append({"step": int(state.global_step), **metrics})


class S2MSProgressCallback(TrainerCallback):
    """The training steps as :func:`sketch2minsurf.progress.progress` shows them: a bar on a
    terminal, a line every tenth of the steps (rate, time left, last loss) in a log file.

    It replaces the Trainer's own tqdm bar, whose ``\\r`` updates make one endless line in a log.
    """

    def __init__(self, desc: str = "train", every: int | None = None):
        self.desc, self.every = desc, every
        self.bar = None
        self.step = 0

    def on_train_begin(self, args, state, control, **kwargs):
        from sketch2minsurf.progress import progress

        if state.is_world_process_zero:
            self.step = int(state.global_step)
            self.bar = progress(total=int(state.max_steps), initial=self.step, desc=self.desc, unit="step",
                                every=self.every)

    def on_step_end(self, args, state, control, **kwargs):
        if self.bar is not None:
            self.bar.update(int(state.global_step) - self.step)
            self.step = int(state.global_step)

    def on_log(self, args, state, control, logs=None, **kwargs):
        if self.bar is not None and logs:
            shown = {k: f"{float(logs[k]):.4g}" for k in ("loss", "learning_rate") if isinstance(logs.get(k), (int, float))}
            if shown:
                self.bar.set_postfix(shown, refresh=False)

    def on_train_end(self, args, state, control, **kwargs):
        if self.bar is not None:
            self.bar.close()
            self.bar = None
