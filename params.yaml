# Parameters of the data stages (subjects, renders, dataset@v1..v4). Defaults are at the paper's
# scale: 3,000 training samples per version and five test sets of the same 100 subjects.
# Tests and quick runs shrink the counts with an override copy of this file, never by editing it.

subjects:
  seed: 2025
  n_train: 3000
  n_val: 150
  n_test: 100
  generator:
    families: [dendritic, ring, ring_spokes, grid, cells, star, mixture]
    family_weights: null          # uniform
    min_nodes: 3
    max_nodes: 16
    size_range: [0.08, 0.18]      # tube radius, for edges about 1 long
    virtual_prob: 0.7
    operator_weights: {link: 0.5, merge: 0.25, offlink: 0.25}
    perpendicular_tol_deg: 25.0
    min_node_gap: 0.35
    max_extent_ratio: 40.0
    max_attempts: 200

renders:
  seed: 7
  workers: 2
  decode_cells_per_radius: 2.0    # decoder grid cells across the thinnest tube's radius
  decode_resolution: [24, 96]     # fewest and most grid cells along the longest side
  decode_remesh: false            # the decoder's isotropic remeshing: 4x the cost, same picture
  decode_retries: 2               # finer grids (x1.6 each) when a built surface has the wrong topology
  max_failed_fraction: 0.02
  modes:
    train: [line, shaded, overlay]
    val: [line, shaded, overlay]
    test: [line, shaded, overlay, sketch, sketch_overlay, scan]
  camera:
    azimuth: [0.0, 360.0]
    elevation: [15.0, 60.0]
    roll: [-8.0, 8.0]
    fill: [0.7, 0.85]
    min_node_gap_px: 14.0
    attempts: 20
  style:
    size: 750
    line_width: 2.0
    crease_deg: 50.0
    min_stroke: 6.0
    depth_eps: 0.02
    shade_range: [40, 235]
    overlay_lightness: 0.55
    stroke_len: [60.0, 220.0]
    wobble: 1.6
    overshoot: [1.0, 8.0]
    pressure: [0.5, 1.4]
    double_prob: 0.15
    scan_rotation: 3.0
    scan_blur: [0.5, 1.1]
    scan_noise: 5.0
    scan_light: [0.78, 1.0]

dataset:
  common:
    sheet_count: 16
    sheet_columns: 4
    sheet_thumb: 300
  # One section per version: dvc.yaml makes dataset@vN depend on dataset.versions.vN and on
  # its prompt's text only, so changing one version's prompt reruns that version alone.
  versions:
    v1: {prompt: TextSimple, images: [line], test_images: ["{treatment}"]}
    v2: {prompt: TextExact, images: [line], test_images: ["{treatment}"]}
    v3: {prompt: TextDetailed, images: [line, shaded], test_images: ["{treatment}", shaded]}
    v4: {prompt: TextDetailed, images: [overlay], test_images: ["{treatment}"]}

# The tiny default VLM (stage base_model, SPEC section 8): built from config and pretrained from
# scratch on the pooled training sets of v1-v4, so every ablation row fine-tunes it with LoRA as
# it would a pretrained VLM. Sized for this machine's two CPU cores.
base_model:
  model:
    arch: qwen2_vl                # or qwen2_5_vl, llava (architecture comparison)
    image_size: 224               # 8 x 8 = 64 image tokens
    vocab_size: 2048
    hidden_size: 128
    layers: 4
    heads: 4
    kv_heads: 2
    intermediate_size: 384
    vision_width: 96
    vision_layers: 4
    vision_heads: 4
    max_position_embeddings: 4096
  pretrain:
    # The learning check's budget: ten minutes of this machine (the cap stops it; 449 of 550
    # steps ran in the recorded check).
    steps: 550
    max_minutes: 10.0
    batch_size: 8
    learning_rate: 2.0e-3
    warmup_steps: 20
    weight_decay: 0.01
    dense_weight: 2.0             # the vision tower's dense node/edge targets; 0 turns them off
    max_length: 1024
    seed: 0
    num_threads: 2
    log_every: 20

# One ablation row's LoRA fine-tuning (stage train, SPEC section 5). These are the CPU settings
# for the tiny model; train_rows.paper_gpu holds the paper's recipe for a real VLM on a GPU node.
train:
  version: v4
  recipe: two_stage               # or single (beta 0 throughout)
  single: {beta: 0.0, steps: 30}
  stage1: {beta: 0.5, steps: 15}
  stage2: {beta: 1.6, steps: 15}
  lora: {rank: 16, alpha: 32, dropout: 0.0, target_modules: all-linear}
  tracking: {uri: "sqlite:///mlruns/mlflow.db", artifacts: mlruns/artifacts, experiment: s2ms-train}
  learning_rate: 5.0e-4
  scheduler: cosine
  warmup_ratio: 0.0
  batch_size: 4
  grad_accum: 1
  max_length: 1024
  dtype: auto
  gradient_checkpointing: false
  save_steps: 10
  save_total_limit: 2
  logging_steps: 5
  seed: 0
  num_threads: 2
  trust_remote_code: false
  max_samples: null
  cache_images: true

# Overlays on `train` for `python -m tasks.train --row NAME` (one level deep for sub-sections).
train_rows:
  single: {recipe: single}
  two_stage: {recipe: two_stage}
  paper_gpu:
    lora: {rank: 64, alpha: 128}
    learning_rate: 2.0e-5
    batch_size: 1
    grad_accum: 8
    max_length: 4096
    dtype: bfloat16
    gradient_checkpointing: true
    single: {steps: 600}
    stage1: {steps: 300}
    stage2: {steps: 300}
