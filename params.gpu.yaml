# The GPU profile: the paper's scale for a real VLM on a GPU node, merged into params.yaml key by
# key (flows/dag.py merge_params) by the `reevaluate/gpu-nightly` deployment, or by hand:
#   python -c "from flows.dag import apply_params_overlay; apply_params_overlay('.', 'params.gpu.yaml')"
# Edit `base_models.vlm.path` to the local model folder of the node (nothing is downloaded).

base_models:
  vlm: {path: /models/Qwen2.5-VL-72B-Instruct}

# The paper's recipe (docs/training.md): LoRA rank 64 / alpha 128 on all linear layers, lr 2e-5
# cosine, batch 1 x 8 accumulation, max length 4096, bf16, 600 steps in total.
train:
  lora: {rank: 64, alpha: 128, dropout: 0.0, target_modules: all-linear}
  learning_rate: 2.0e-5
  batch_size: 1
  grad_accum: 8
  max_length: 4096
  dtype: bfloat16
  gradient_checkpointing: true
  save_steps: 50
  logging_steps: 10
  num_threads: 8

# Every ablation training at the paper's step counts, on the real VLM. The rows' `seeds` (three
# for the rows the claims compare) and the `claims` section come from params.yaml unchanged, so
# the report measures the same claims at this scale.
train_rows:
  v1_0: {base_model: vlm, single: {steps: 600}}
  v1_2: {base_model: vlm, single: {steps: 900}}
  v2_0: {base_model: vlm, single: {steps: 300}}
  v2_1: {base_model: vlm, single: {steps: 600}}
  v2_2: {base_model: vlm, single: {steps: 600}}
  v3_0: {base_model: vlm, single: {steps: 600}}
  v3_1: {base_model: vlm, single: {steps: 600}}
  v3_2: {base_model: vlm, single: {steps: 600}}
  v4_0: {base_model: vlm, stage1: {steps: 300}, stage2: {steps: 300}}
  v4_1: {base_model: vlm, stage1: {steps: 300}, stage2: {steps: 300}}
  v4_2: {base_model: vlm, stage1: {steps: 300}, stage2: {steps: 300}}

# All 100 images of each test set, three samples per image for the spread at temperature 1.0.
evaluate:
  max_images: null
  samples: 3
  # One process: two workers would each hold the model on the one GPU.
  workers: 1
  batch_size: 8
  max_new_tokens: 2048
  num_threads: 8

# The architecture table names the real model for the rows that now fine-tune it.
rows:
  v3_2: {arch: Qwen2.5-VL-72B-Instruct}
  v4_2: {arch: Qwen2.5-VL-72B-Instruct}
