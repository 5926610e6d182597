"""One ablation row's fine-tuning: single-stage (beta 0) or two-stage (beta 0.5, then 1.6).

:func:`run_training` is the recipe; every stage goes the same way:

1. load the base VLM (the tiny one or a local real one) and its processor;
2. wrap it in a fresh LoRA adapter, or, for stage two, in stage one's adapter (trainable);
3. open (or resume) the stage's MLflow run and log every resolved parameter, the dataset version
   and its DVC hash, beta and steps;
4. train with :class:`S2MSTrainer`, checkpointing every ``save_steps``; a stage folder with a
   checkpoint resumes from the last one;
5. save the adapter and the resolved config, log them as artifacts with the curves, and write
   ``run.json`` (with the run id) into the stage folder; a stage with ``run.json`` is done and is
   skipped when the row is run again. An exception marks the run FAILED and propagates.

Output layout (the ``train`` DVC stage's ``out``)::

    out/stage1/{adapter/, checkpoints/, run.json, resolved_config.json, curves.csv}
    out/stage2/...
    out/train.json      # recipe, final adapter, run ids per stage
    out/seeds/<seed>/   # with train.seeds: the same layout for every seed after the first

:func:`run_seeds` trains a row once per seed of ``train.seeds`` in one process (a stage's
start-up, imports and data loading, is a large part of a short training's time): the first
seed into ``out`` (what every reader of the row's training uses), the others into
``out/seeds/<seed>/``; the row's ``train.json`` lists them (``seeds``, ``seed_trainings``).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any, Mapping, Sequence

from sketch2minsurf.skeleton import atomic_write_text

from .params import StageParams, TrainParams

__all__ = ["run_training", "run_seeds", "run_stage", "attach_lora", "last_checkpoint", "seed_dir", "SEEDS_DIR"]

#: Folder of a row's training under which every seed after the first trains.
SEEDS_DIR = "seeds"


def seed_dir(out_dir: str | Path, seed: int) -> Path:
    """Where seed ``seed`` (not the row's first) of a row's training lives."""
    return Path(out_dir) / SEEDS_DIR / str(int(seed))


def last_checkpoint(ckpt_dir: Path) -> str | None:
    if not ckpt_dir.is_dir():
        return None
    cks = [p for p in ckpt_dir.glob("checkpoint-*") if p.is_dir() and p.name.split("-")[-1].isdigit()]
    # A checkpoint is complete once the Trainer wrote its state; a half-written one is skipped.
    cks = [p for p in cks if (p / "trainer_state.json").is_file()]
    return str(max(cks, key=lambda p: int(p.name.split("-")[-1]))) if cks else None


def attach_lora(model, params: TrainParams, init_adapter: str | Path | None = None):
    """A peft model: a new LoRA adapter from ``params.lora``, or ``init_adapter`` loaded trainable."""
    from peft import LoraConfig, PeftModel, get_peft_model

    if init_adapter is not None:
        from sketch2minsurf.models.load import check_adapter

        return PeftModel.from_pretrained(model, str(check_adapter(init_adapter)), is_trainable=True)
    lp = params.lora
    cfg = LoraConfig(
        r=lp.rank, lora_alpha=lp.alpha, lora_dropout=lp.dropout,
        target_modules=lp.target_modules if isinstance(lp.target_modules, str) else list(lp.target_modules),
        bias="none", task_type="CAUSAL_LM",
    )
    return get_peft_model(model, cfg)


def _checkpointing(on: bool) -> dict[str, Any]:
    # transformers renamed gradient_checkpointing to activation_checkpointing; pass whichever
    # this version has, and nothing when off (the old name warns even when False).
    if not on:
        return {}
    from transformers import TrainingArguments

    name = "activation_checkpointing" if "activation_checkpointing" in TrainingArguments.__dataclass_fields__ else "gradient_checkpointing"
    return {name: True, "gradient_checkpointing_kwargs": {"use_reentrant": False}}


def _training_args(params: TrainParams, stage: StageParams, out: Path):
    import torch

    from .s2ms_config import S2MSConfig

    cuda = torch.cuda.is_available()
    bf16 = cuda and params.dtype in ("auto", "bfloat16") and torch.cuda.is_bf16_supported()
    return S2MSConfig(
        output_dir=str(out / "checkpoints"),
        beta=stage.beta,
        version=params.version,
        max_steps=stage.steps,
        learning_rate=params.learning_rate,
        lr_scheduler_type=params.scheduler,
        warmup_steps=params.warmup_ratio,  # a float in [0, 1) is a ratio of the steps
        per_device_train_batch_size=params.batch_size,
        gradient_accumulation_steps=params.grad_accum,
        **_checkpointing(params.gradient_checkpointing),
        bf16=bf16,
        save_strategy="steps",
        save_steps=params.save_steps,
        save_total_limit=params.save_total_limit,
        logging_steps=params.logging_steps,
        report_to="none",  # our callback logs to MLflow, with the S2MS statistics
        remove_unused_columns=False,  # the collator's s2ms_gt must reach compute_loss
        dataloader_num_workers=0,
        seed=params.seed,
        data_seed=params.seed,
        use_cpu=not cuda,
        disable_tqdm=False,
    )


def run_stage(name: str, stage: StageParams, params: TrainParams, *, base_model: str | Path, records: Sequence,
              out_dir: str | Path, init_adapter: str | Path | None = None, log_params: Mapping[str, Any] | None = None,
              tags: Mapping[str, str] | None = None, callbacks: Sequence = (), title: str | None = None,
              parent_run_id: str | None = None) -> dict[str, Any]:
    """Train one stage into ``out_dir`` (see the module docstring); returns its ``run.json``.

    The stage's MLflow run is named ``<title> / <stage>`` (``v4.2 / stage2``; the stage alone
    without a title) and is a child of ``parent_run_id`` when given."""
    import torch

    from sketch2minsurf.models.hub import save_processor
    from sketch2minsurf.models.load import load_vlm

    from .data import S2MSCollator, S2MSDataset
    from .s2ms_trainer import S2MSTrainer
    from transformers.trainer_callback import ProgressCallback

    from .callback import S2MSProgressCallback, S2MSTrackingCallback
    from .tracking import _mlflow, flatten, open_run, run_title

    out = Path(out_dir)
    done = out / "run.json"
    if done.is_file():
        return json.loads(done.read_text())
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(params.num_threads)
    # Under `accelerate launch` / torchrun every process runs this; only rank 0 tracks and writes.
    main = int(os.environ.get("RANK", "0")) == 0
    mlflow = _mlflow()
    tp = params.tracking
    run_id = None
    if main:
        run = open_run(tp.uri, tp.experiment, tp.artifacts, out / "mlflow_run_id", run_title(title, name) if title else name,
                       {"stage": name, "recipe": params.recipe, **dict(tags or {})}, parent_run_id=parent_run_id)
        run_id = run.info.run_id
    try:
        # 1-2. Model, processor, adapter. The LoRA matrices are drawn from torch's global
        # generator before the Trainer seeds it, so seed it here: the same seed gives the same
        # adapter on every run.
        from transformers import set_seed

        set_seed(params.seed)
        model, processor = load_vlm(base_model, dtype=params.dtype, trust_remote_code=params.trust_remote_code)
        retarget = None
        if params.tower_order and getattr(model, "node_copy", False):
            from .pretrain import tower_order_targets

            retarget = tower_order_targets(model)  # the tower, which the adapter leaves as it is
        model = attach_lora(model, params, init_adapter)
        trainable = sum(p.numel() for p in model.parameters() if p.requires_grad)
        total = sum(p.numel() for p in model.parameters())
        # 3. Parameters (logged once: a resumed run already holds them).
        resolved = {
            "stage": name, "beta": stage.beta, "steps": stage.steps, "base_model": str(base_model),
            "init_adapter": str(init_adapter) if init_adapter else "", "train": params.as_dict(),
            "trainable_params": trainable, "total_params": total, "train_records": len(records),
            **dict(log_params or {}),
        }
        if main:
            if not mlflow.get_run(run_id).data.params:
                mlflow.log_params(flatten(resolved))
            atomic_write_text(out / "resolved_config.json", json.dumps(resolved, indent=2, default=str) + "\n")
        # 4. Train, resuming from the last complete checkpoint.
        callback = S2MSTrackingCallback(enabled=main)
        trainer = S2MSTrainer(
            model=model, args=_training_args(params, stage, out), train_dataset=S2MSDataset(records),
            data_collator=S2MSCollator(processor, params.max_length, cache=params.cache_images, retarget=retarget), processing_class=processor, callbacks=[callback, *callbacks],
        )
        callback.trainer = trainer
        if main:  # our bar: plain lines when the output is a log file, not one endless \r line
            trainer.remove_callback(ProgressCallback)
            trainer.add_callback(S2MSProgressCallback(f"train {name}"))
        resume = last_checkpoint(out / "checkpoints")
        t0 = time.time()
        result = trainer.train(resume_from_checkpoint=resume)
        # 5. Adapter, config, curves, run id.
        info = {"stage": name, "run_id": run_id, "beta": stage.beta, "steps": stage.steps,
                "adapter": "adapter", "global_step": int(trainer.state.global_step),
                "resumed_from": resume, "train_loss": float(result.training_loss)}
        if not main:
            trainer.accelerator.wait_for_everyone()  # rank 0 writes the adapter the next stage reads
            return info
        model.save_pretrained(str(out / "adapter"), safe_serialization=True)
        # The stock processor files, so tools without this package read the adapter folder too.
        save_processor(processor, out / "adapter", model.base_model.model.config.model_type)
        curves = out / "curves.csv"
        keys = sorted({k for h in callback.history for k in h})
        atomic_write_text(curves, ",".join(keys) + "\n" + "".join(",".join(str(h.get(k, "")) for k in keys) + "\n" for h in callback.history))
        mlflow.log_metrics({"train_runtime_s": float(time.time() - t0), "final_train_loss": float(result.training_loss)})
        mlflow.log_artifacts(str(out / "adapter"), artifact_path="adapter")
        mlflow.log_artifact(str(out / "resolved_config.json"))
        mlflow.log_artifact(str(curves))
        atomic_write_text(done, json.dumps(info, indent=2) + "\n")
        mlflow.end_run(status="FINISHED")
        trainer.accelerator.wait_for_everyone()
        return info
    except BaseException:
        # KeyboardInterrupt and kills by signal land here too: the run is FAILED, but its id
        # file and checkpoints stay, so starting the stage again resumes it.
        if main:
            mlflow.end_run(status="FAILED")
        raise


def run_training(params: TrainParams, *, base_model: str | Path, dataset_dir: str | Path, renders_dir: str | Path,
                 out_dir: str | Path, lock_path: str | Path | None = "dvc.lock", row: str | None = None,
                 title: str | None = None) -> dict[str, Any]:
    """The recipe of ``params`` (single or two-stage) on ``dataset_dir``/train.jsonl; writes ``train.json``.

    ``title`` names the runs in MLflow (the table's names of the rows this training serves,
    ``v4.2``; by default ``row``). A recipe of several stages gets one training run
    (``v4.2 / train``) with a child run per stage, so the runs table shows them together.
    """
    from .data import load_ground_truth, load_records, select_records
    from .tracking import dataset_hash

    out = Path(out_dir)
    gt = load_ground_truth(renders_dir)
    records = load_records(Path(dataset_dir) / "train.jsonl", gt, images_root=renders_dir)
    records = select_records(records, prompt=params.prompt, fraction=params.data_fraction, seed=params.seed)
    log = {"dataset_version": params.version, "dataset_dir": str(dataset_dir),
           "dataset_dvc_md5": dataset_hash(dataset_dir, lock_path), "row": row or ""}
    tags = {"dataset_version": params.version, "seed": str(params.seed), **({"row": row} if row else {})}
    title = title or row
    stages = list(params.stages())
    main = int(os.environ.get("RANK", "0")) == 0
    parent = _open_training_run(params, out, title, tags) if main and len(stages) > 1 else None
    runs: dict[str, Any] = {}
    adapter: Path | None = None
    try:
        for name, stage in stages:
            info = run_stage(name, stage, params, base_model=base_model, records=records, out_dir=out / name,
                             init_adapter=adapter, log_params=log, tags=tags, title=title, parent_run_id=parent)
            runs[name] = info
            adapter = out / name / "adapter"
        if not main:
            return {"runs": {k: v["run_id"] for k, v in runs.items()}}
        summary = {"recipe": params.recipe, "version": params.version, "row": row, "adapter": str(adapter.relative_to(out)),
                   "base_model": str(base_model), "dataset_dvc_md5": log["dataset_dvc_md5"],
                   "runs": {k: v["run_id"] for k, v in runs.items()}, "stages": runs, "params": asdict(params)}
        if parent:
            summary["training_run"] = parent
        atomic_write_text(out / "train.json", json.dumps(summary, indent=2, default=str) + "\n")
    except BaseException:
        if parent:
            from .tracking import close_parent_run

            close_parent_run(params.tracking.uri, parent, ok=False)
        raise
    if parent:
        from .tracking import close_parent_run

        close_parent_run(params.tracking.uri, parent, ok=True,
                         params={"recipe": params.recipe, **{k: v for k, v in log.items()},
                                 **{f"{n}.{k}": info[k] for n, info in runs.items() for k in ("beta", "steps")}},
                         artifacts=(out / "train.json",))
    return summary


def run_seeds(params: TrainParams, *, base_model: str | Path, dataset_dir: str | Path, renders_dir: str | Path,
              out_dir: str | Path, lock_path: str | Path | None = "dvc.lock", row: str | None = None,
              title: str | None = None) -> dict[str, Any]:
    """:func:`run_training` once per seed of ``params.seed_list()`` (module docstring).

    Returns the first seed's summary; with several seeds it also holds ``seeds`` (all of them,
    in order) and ``seed_trainings`` (seed -> its folder, relative to ``out_dir``), and so does
    the row's ``train.json``, rewritten once every seed is trained.
    """
    from dataclasses import replace

    seeds = params.seed_list()
    out = Path(out_dir)
    title = title or row
    common = dict(base_model=base_model, dataset_dir=dataset_dir, renders_dir=renders_dir, lock_path=lock_path, row=row)
    summary = run_training(replace(params, seed=seeds[0]), out_dir=out, title=title, **common)
    if len(seeds) == 1 or "stages" not in summary:  # one seed, or another rank's process of a distributed run
        return summary
    trainings = {}
    for s in seeds[1:]:
        folder = seed_dir(out, s)
        run_training(replace(params, seed=s), out_dir=folder, title=f"{title} seed {s}" if title else f"seed {s}", **common)
        trainings[str(s)] = str(folder.relative_to(out))
    summary = {**summary, "seeds": list(seeds), "seed_trainings": trainings}
    atomic_write_text(out / "train.json", json.dumps(summary, indent=2, default=str) + "\n")
    return summary


def _open_training_run(params: TrainParams, out: Path, title: str | None, tags: Mapping[str, str]) -> str:
    """The row's training run, parent of its stages' runs (:func:`.tracking.open_parent_run`)."""
    from .tracking import open_parent_run, run_title

    tp = params.tracking
    return open_parent_run(tp.uri, tp.experiment, tp.artifacts, out / "mlflow_run_id",
                           run_title(title, "train") if title else "train", {"stage": "train", "recipe": params.recipe, **tags})
