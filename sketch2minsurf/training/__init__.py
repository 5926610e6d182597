"""LoRA fine-tuning with the S2MS loss (docs/training.md), on transformers and peft.

Read it as a recipe, one module per step: ``params`` (typed, frozen settings from
``params.yaml``), ``data`` (ShareGPT records and their ground truth into model batches),
``s2ms_config`` / ``s2ms_trainer`` (the Trainer whose ``compute_loss`` scales each sample's
cross-entropy by its detached reward factor), ``tracking`` (MLflow), ``run`` (one stage, or the
two-stage recipe, with checkpoints and resume); ``pretrain`` trains the tiny default VLM from
scratch before any row fine-tunes it. The learning check, which evaluates a trained model, lives
in :mod:`sketch2minsurf.evaluation.learning_check`.
The domain library does not import this package; it imports torch, transformers and peft.
"""
