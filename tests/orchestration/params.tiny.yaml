# Tiny sizes for the orchestration tests, merged into params.yaml of a temporary copy of the
# repository by the flows' params_overlay. A stage added to dvc.yaml adds its own tiny settings
# here (fewest samples, steps, test images) so that the end-to-end test stays within minutes.
subjects: {n_train: 4, n_val: 2, n_test: 3}
renders: {workers: 1}
dataset:
  common: {sheet_count: 4, sheet_columns: 2, sheet_thumb: 150}
# Training (base_model, train): the tiny model of tests/training at a few steps.
# The default architecture (fast_vlm) with a two-stage ResNet: stride 8, 7 x 7 tokens at 56 px.
base_model:
  model: {image_size: 56, hidden_size: 32, layers: 2, heads: 2, kv_heads: 1,
          intermediate_size: 64, vision_width: 32, vision_layers: 1, vision_heads: 2,
          conv_stem: 4, conv_widths: [8, 16]}
  pretrain: {steps: 3, vision_steps: 2, vision_batch_size: 2, batch_size: 2, warmup_steps: 0, log_every: 1, max_length: 2048}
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
# Two rows of each table part (single- and two-stage on v4) and both baselines, on the one tiny
# base model: `replace_sections` replaces these sections whole instead of merging them.
replace_sections: [base_models, train_rows, rows, baselines, claims]
base_models:
  tiny: {}
train_rows:
  v3_2: {base_model: tiny, version: v4, recipe: single, single: {steps: 2}}
  v4_2: {base_model: tiny, version: v4, recipe: two_stage, stage1: {beta: 0.5, steps: 1}, stage2: {beta: 1.6, steps: 1}}
rows:
  v3_2: {name: v3.2, label: "+ Shadow overlay input", training: v3_2, version: v4, temperature: 1.0, top_p: 0.95, tables: [ablation, architecture], arch: fast_vlm}
  v4_2: {name: v4.2, label: "Best model", training: v4_2, version: v4, temperature: 1.0, top_p: 0.95, tables: [ablation, architecture], arch: fast_vlm}
baselines:
  classical: {name: classical, label: "Classical skeletonisation (no learning)", method: classical, version: v4, tables: [ablation]}
  prior: {name: prior, label: "Most common training skeleton", method: prior, version: v4, tables: [ablation]}
# The one claim both rows test; the training seeds stay one per row.
claims:
  s2ms_loss: {claim: "The two-stage S2MS loss beats single-stage plain cross-entropy", a: v4_2, b: v3_2}
evaluate: {max_images: 2, batch_size: 2, max_new_tokens: 64}
decode_predictions: {sheet_count: 2}
