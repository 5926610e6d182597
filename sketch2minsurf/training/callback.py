"""The Trainer callback that logs a stage's curves and S2MS statistics to its MLflow run."""

from __future__ import annotations

from transformers import TrainerCallback

from .tracking import _mlflow

__all__ = ["S2MSTrackingCallback"]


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
