# The architecture profile: the paper's second table (single-stage against two-stage (+Reward)
# training, per architecture) with every tiny architecture given the default model's budget and
# recipe: the same `base_model` pretraining (the dense vision phase, then the joint phase, the
# same steps, losses and seed), the same LoRA trainings as rows v3.2 and v4.2 (three seeds), the
# same evaluation. Only `model.arch` differs, so the table compares architectures at equal cost.
# The default model (fast_vlm) is rows v3_2 and v4_2 of params.yaml. Merged into params.yaml key
# by key (flows/dag.py merge_params):
#   python -c "from flows.dag import apply_params_overlay as a; a('.', 'params.arch.yaml')"
#   dvc repro
# or `prefect deployment run train-eval/default --param params_overlay=params.arch.yaml`. On two
# CPU cores each added base model pretrains for about as long as the default one (15-20 minutes),
# so this profile adds about an hour to the default run.

base_models:
  tiny_qwen2_vl: {model: {arch: qwen2_vl}}
  tiny_qwen2_5_vl: {model: {arch: qwen2_5_vl}}
  tiny_llava: {model: {arch: llava}}

# The recipes of v3_2 (single-stage, plain cross-entropy) and v4_2 (two-stage, betas 0.5 / 1.6)
# on v4, per architecture.
train_rows:
  qwen2_vl_single: {base_model: tiny_qwen2_vl, version: v4, recipe: single, single: {steps: 60}, seeds: [0, 1, 2]}
  qwen2_vl_two_stage: {base_model: tiny_qwen2_vl, version: v4, recipe: two_stage, stage1: {beta: 0.5, steps: 30}, stage2: {beta: 1.6, steps: 30}, seeds: [0, 1, 2]}
  qwen2_5_vl_single: {base_model: tiny_qwen2_5_vl, version: v4, recipe: single, single: {steps: 60}, seeds: [0, 1, 2]}
  qwen2_5_vl_two_stage: {base_model: tiny_qwen2_5_vl, version: v4, recipe: two_stage, stage1: {beta: 0.5, steps: 30}, stage2: {beta: 1.6, steps: 30}, seeds: [0, 1, 2]}
  llava_single: {base_model: tiny_llava, version: v4, recipe: single, single: {steps: 60}, seeds: [0, 1, 2]}
  llava_two_stage: {base_model: tiny_llava, version: v4, recipe: two_stage, stage1: {beta: 0.5, steps: 30}, stage2: {beta: 1.6, steps: 30}, seeds: [0, 1, 2]}

rows:
  qwen2_vl_single: {name: qwen2_vl single, label: "tiny Qwen2-VL", training: qwen2_vl_single, version: v4, temperature: 1.0, top_p: 0.95, tables: [architecture], arch: qwen2_vl}
  qwen2_vl_two_stage: {name: qwen2_vl two-stage, label: "tiny Qwen2-VL (+Reward)", training: qwen2_vl_two_stage, version: v4, temperature: 1.0, top_p: 0.95, tables: [architecture], arch: qwen2_vl}
  qwen2_5_vl_single: {name: qwen2_5_vl single, label: "tiny Qwen2.5-VL", training: qwen2_5_vl_single, version: v4, temperature: 1.0, top_p: 0.95, tables: [architecture], arch: qwen2_5_vl}
  qwen2_5_vl_two_stage: {name: qwen2_5_vl two-stage, label: "tiny Qwen2.5-VL (+Reward)", training: qwen2_5_vl_two_stage, version: v4, temperature: 1.0, top_p: 0.95, tables: [architecture], arch: qwen2_5_vl}
  llava_single: {name: llava single, label: "tiny LLaVA", training: llava_single, version: v4, temperature: 1.0, top_p: 0.95, tables: [architecture], arch: llava}
  llava_two_stage: {name: llava two-stage, label: "tiny LLaVA (+Reward)", training: llava_two_stage, version: v4, temperature: 1.0, top_p: 0.95, tables: [architecture], arch: llava}

# The architecture table's claims, one per architecture, as arch_fast_vlm of params.yaml.
claims:
  arch_qwen2_vl:
    claim: "Two-stage (+Reward) beats single-stage: tiny Qwen2-VL"
    a: qwen2_vl_two_stage
    b: qwen2_vl_single
    table: architecture
  arch_qwen2_5_vl:
    claim: "Two-stage (+Reward) beats single-stage: tiny Qwen2.5-VL"
    a: qwen2_5_vl_two_stage
    b: qwen2_5_vl_single
    table: architecture
  arch_llava:
    claim: "Two-stage (+Reward) beats single-stage: tiny LLaVA"
    a: llava_two_stage
    b: llava_single
    table: architecture
