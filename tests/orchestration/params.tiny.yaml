# Tiny sizes for the orchestration tests, merged into params.yaml of a temporary copy of the
# repository by the flows' params_overlay. A stage added to dvc.yaml adds its own tiny settings
# here (fewest samples, steps, test images) so that the end-to-end test stays within minutes.
subjects: {n_train: 4, n_val: 2, n_test: 3}
renders: {workers: 1}
dataset:
  common: {sheet_count: 4, sheet_columns: 2, sheet_thumb: 150}
# Training (base_model, train): the tiny model of tests/training at a few steps.
base_model:
  model: {image_size: 56, hidden_size: 32, layers: 2, heads: 2, kv_heads: 1,
          intermediate_size: 64, vision_width: 32, vision_layers: 1, vision_heads: 2}
  pretrain: {steps: 3, batch_size: 2, warmup_steps: 0, log_every: 1, max_length: 2048}
train:
  single: {steps: 2}
  stage1: {steps: 2}
  stage2: {steps: 2}
  lora: {rank: 4, alpha: 8}
  batch_size: 2
  grad_accum: 1
  max_length: 2048
  save_steps: 2
  logging_steps: 1
