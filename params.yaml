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
  # The picture's decoder grid; the rest of the render's decode (raw marching cubes, up to two
  # grids x1.6 finer on a wrong topology) is sketch2minsurf.render.RENDER_DECODE.
  decode_cells_per_radius: 2.0    # decoder grid cells across the thinnest tube's radius
  decode_resolution: [24, 96]     # fewest and most grid cells along the longest side
  max_failed_fraction: 0.02
  modes:
    train: [line, shaded, overlay]
    val: [line, shaded, overlay]
    # freehand: the held-out drawing style (sketch2minsurf/render/freehand.py), test only: the
    # stage refuses it in train and val, so no model is trained on it.
    test: [line, shaded, overlay, sketch, sketch_overlay, scan, freehand]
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
  freehand:
    depth_jump_px: 14.0
    fold_deg: 75.0
    simplify_px: 1.2
    min_outline: 12.0
    stroke_len: [45.0, 160.0]
    width: [1.6, 3.0]
    retrace_prob: 0.55
    retrace_offset: [0.7, 2.4]
    jitter: 0.9
    overshoot: [3.0, 14.0]
    shadow_level: [0.15, 0.35]
    hatch_spacing: [6.0, 10.0]
    hatch_len: 55.0
    stipple_prob: 0.3
    paper: [232, 250]
    grain: 4.0

dataset:
  common:
    sheet_count: 16
    sheet_columns: 4
    sheet_thumb: 300
    # The test files test_<set>.jsonl of every version, one per test treatment; freehand is the
    # held-out style (evaluate.held_out), the other five the paper's test sets.
    test_sets: [line, overlay, sketch, sketch_overlay, scan, freehand]
  # One section per version: dvc.yaml makes dataset@vN depend on dataset.versions.vN and on
  # its prompt's text only, so changing one version's prompt reruns that version alone.
  versions:
    v1: {prompt: TextSimple, images: [line], test_images: ["{treatment}"]}
    v2: {prompt: TextExact, images: [line], test_images: ["{treatment}"]}
    v3: {prompt: TextDetailed, images: [line, shaded], test_images: ["{treatment}", shaded]}
    v4: {prompt: TextDetailed, images: [overlay], test_images: ["{treatment}"]}

# The tiny default VLM (stage base_model, docs/training.md): built from config and pretrained from
# scratch on the pooled training sets of v1-v4, so every ablation row fine-tunes it with LoRA as
# it would a pretrained VLM. Sized for this machine's two CPU cores. The default is transformers'
# FastVLM wiring with a small ResNet tower: the from-scratch ViT of the Qwen architectures does
# not learn to count nodes in this budget, the ResNet does (docs/learning-check.md).
base_model:
  model:
    arch: fast_vlm                # or qwen2_vl, qwen2_5_vl, llava (the architecture comparison)
    image_size: 224               # fast_vlm: 7 x 7 = 49 image tokens (and the node tokens); Qwen: 8 x 8 = 64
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
    conv_stem: 16                 # fast_vlm only: ResNet stem channels (7 x 7 conv, stride 2, max-pool)
    conv_widths: [32, 48, 64, 96] # fast_vlm only: stage widths; stride 4 x 2^(stages - 1) = 32, 7 x 7 tokens at 224 px
    conv_depth: 2                 # fast_vlm only: basic blocks per stage (2: a wider view per token, counts right 0.35 -> 0.42)
    node_tokens: 16               # fast_vlm only: one more image token per node the stride-8 heatmap finds (base model's count on overlay 0.56 -> 0.63)
    node_threshold: 0.4           # fast_vlm only: the heat above which a peak is a node
    node_copy: true               # fast_vlm with node tokens: the output layer can copy a node token's x or y into a number
    heat_context: true            # fast_vlm with node tokens: the heatmap also reads the last stage (the tower's count on sketches 0.44 -> 0.52, scans 0.38 -> 0.46)
  pretrain:
    # First the tower alone on the dense targets (vision_steps), then the language model on the
    # descriptions with the tower frozen (but the node tokens' map), with the copy head: 12-15 minutes of this machine's two cores. The budget
    # is the steps; max_minutes is only a safety stop, far above the time the steps take: when it
    # fires the stage fails and writes no model (raise it on a very busy machine).
    steps: 800
    max_minutes: 120.0
    batch_size: 8
    learning_rate: 2.0e-3
    warmup_steps: 20
    weight_decay: 0.01
    vision_steps: 500             # dense-only steps of the vision tower before the joint phase
    vision_batch_size: 16
    vision_lr_scale: 0.0          # vision tower's lr in the joint phase, relative; 0 freezes it
    count_weight: 4.0             # CE weight of the answer's first token (it holds node_count)
    count_class_weight: 1.0       # node count as a class in every image token (dense loss)
    heatmap_weight: 1.0           # the node heatmap at stride 8 (node_tokens reads its peaks; alone, the base model's count on overlay 0.41 -> 0.56)
    presence_weight: 4.0          # a node cell's presence in the dense loss (empty cells weigh 1)
    pointer_weight: 0.0           # attention supervision: head 0 of the last pointer_layers layers looks at the next number's node
    pointer_layers: 2
    copy_weight: 1.0              # with node_copy: supervision of the copy head (which node token; x, y or neither)
    tower_order: true             # with node_copy: answers taught in the order the tower found the nodes (the base model's x error on overlay 0.066 -> 0.026)
    augment: 0.5                  # half the pictures on other paper, in other ink, noisier (counts right on scans: 0.10 -> 0.36)
    number_sigma: 0.05            # a number's target spread over its neighbours (the base model's x error: 0.30 -> 0.17)
    max_length: 1024
    seed: 0
    num_threads: 2
    log_every: 20

# The LoRA fine-tuning every training of train_rows starts from (stages train@<key>,
# docs/training.md). These are the CPU settings for the tiny model; params.gpu.yaml holds the
# paper's recipe for a real VLM on a GPU node.
# Every row of train_rows names its dataset version, its recipe (single: beta 0 throughout, or
# two_stage) and its stages' steps (and a two-stage row its betas), so they are not set here.
train:
  single: {beta: 0.0}
  lora: {rank: 16, alpha: 32, dropout: 0.0, target_modules: all-linear}
  # Block style: DVC rewrites params.yaml for `dvc exp run -S` and would write the URI unquoted
  # into a flow mapping, where its colon breaks the file.
  tracking:
    uri: "sqlite:///mlruns/mlflow.db"
    artifacts: mlruns/artifacts
    experiment: s2ms-train
  learning_rate: 5.0e-4
  scheduler: cosine
  warmup_ratio: 0.0
  batch_size: 2
  grad_accum: 1
  max_length: 1024
  dtype: auto
  gradient_checkpointing: false
  save_steps: 10
  save_total_limit: 2
  logging_steps: 5
  seed: 0
  # One thread: a 48-step training took 11 CPU s on one and 44-132 on two of this machine's
  # shared cores (benchmarks/RESULTS-lora-curve.md).
  num_threads: 1
  trust_remote_code: false
  cache_images: true
  # With a node-copy base model: answers taught in the order its tower finds the nodes, as in
  # pretraining (base_model.pretrain.tower_order). In reading order a LoRA training of 60 steps
  # could undo the copy of x (one of three seeds: x error 0.03 -> 0.09).
  tower_order: true

# The trainings of the ablation rows: overlays on `train` (deep-merged, as profiles are), one
# `train@<key>` DVC stage each (`python -m tasks.train --row <key>`). Steps are at CPU scale, 1/10
# of the paper's (600 -> 60, 900 -> 90, 300 -> 30): from about 24 steps on, a row's adapter changes
# the node counts of 10-20 % of the test images, and a training of 60 steps costs about 9 CPU
# seconds (benchmarks/RESULTS-lora-curve.md; no step count moved the score measurably, because the
# base model is pretrained on the same descriptions); params.gpu.yaml restores the paper's recipe.
# `base_model` names an entry of `base_models` (the folder data/models/<key>); `prompt` replaces the dataset's prompt (v2.1, v3.0);
# `data_fraction` keeps that share of the training records (v2.2, v3.0).
# `seeds` trains a row once per seed in its one stage (the first into data/train/<key>, the others
# into data/train/<key>/seeds/<seed>/), and its evaluation scores every seed: the rows that a claim
# of the `claims` section compares get three, so the tables show the spread over training seeds.
# The architecture table's rows for the other tiny architectures are in the profile params.arch.yaml.
train_rows:
  v1_0: {base_model: tiny, version: v1, recipe: single, single: {steps: 60}, seeds: [0, 1, 2]}
  v1_2: {base_model: tiny, version: v1, recipe: single, single: {steps: 90}, seeds: [0, 1, 2]}
  v2_0: {base_model: tiny, version: v2, recipe: single, single: {steps: 30}, seeds: [0, 1, 2]}
  v2_1: {base_model: tiny, version: v2, recipe: single, single: {steps: 60}, prompt: TextDetailed}
  v2_2: {base_model: tiny, version: v2, recipe: single, single: {steps: 60}, data_fraction: 0.5, seeds: [0, 1, 2]}
  v3_0: {base_model: tiny, version: v2, recipe: single, single: {steps: 60}, prompt: TextDetailed, data_fraction: 0.5}
  v3_1: {base_model: tiny, version: v3, recipe: single, single: {steps: 60}}
  v3_2: {base_model: tiny, version: v4, recipe: single, single: {steps: 60}, seeds: [0, 1, 2]}
  v4_0: {base_model: tiny, version: v3, recipe: two_stage, stage1: {beta: 0.5, steps: 30}, stage2: {beta: 1.0, steps: 30}}
  v4_1: {base_model: tiny, version: v4, recipe: two_stage, stage1: {beta: 0.5, steps: 30}, stage2: {beta: 1.0, steps: 30}}
  v4_2: {base_model: tiny, version: v4, recipe: two_stage, stage1: {beta: 0.5, steps: 30}, stage2: {beta: 1.6, steps: 30}, seeds: [0, 1, 2]}


# The base models the trainings fine-tune, one `base_model@<key>` stage each: overlays on
# `base_model` (a tiny architecture pretrained here), or `path:` a local Hugging Face VLM folder
# (a real VLM on a GPU node; nothing is pretrained then). The default run pretrains the default
# model only; the profile params.arch.yaml adds the other tiny architectures (tiny_qwen2_vl,
# tiny_qwen2_5_vl, tiny_llava), each with this same budget and recipe, and their table rows.
base_models:
  tiny: {}

# The rows of the paper's tables, in the paper's order: which training a row evaluates (a key of
# train_rows; its dataset version repeated as `version`, checked against the training) and how
# it samples. v1.0 and v1.1 are one training sampled two ways. `tables` says where a row appears;
# `arch` groups the architecture table.
rows:
  v1_0: {name: v1.0, label: "Baseline", training: v1_0, version: v1, temperature: 0.1, top_p: 0.5, tables: [ablation]}
  v1_1: {name: v1.1, label: "+ Higher sampling diversity", training: v1_0, version: v1, temperature: 1.0, top_p: 0.95, tables: [ablation]}
  v1_2: {name: v1.2, label: "+ Extended training time", training: v1_2, version: v1, temperature: 1.0, top_p: 0.95, tables: [ablation]}
  v2_0: {name: v2.0, label: "+ Early stop regularization", training: v2_0, version: v2, temperature: 1.0, top_p: 0.95, tables: [ablation]}
  v2_1: {name: v2.1, label: "+ Step-by-step prompt", training: v2_1, version: v2, temperature: 1.0, top_p: 0.95, tables: [ablation]}
  v2_2: {name: v2.2, label: "Reduced dataset", training: v2_2, version: v2, temperature: 1.0, top_p: 0.95, tables: [ablation]}
  v3_0: {name: v3.0, label: "+ Step-by-step prompt (small data)", training: v3_0, version: v2, temperature: 1.0, top_p: 0.95, tables: [ablation]}
  v3_1: {name: v3.1, label: "+ Multimodal integration", training: v3_1, version: v3, temperature: 1.0, top_p: 0.95, tables: [ablation]}
  v3_2: {name: v3.2, label: "+ Shadow overlay input", training: v3_2, version: v4, temperature: 1.0, top_p: 0.95, tables: [ablation, architecture], arch: fast_vlm}
  v4_0: {name: v4.0, label: "+ Two-stage with line drawings", training: v4_0, version: v3, temperature: 1.0, top_p: 0.95, tables: [ablation]}
  v4_1: {name: v4.1, label: "+ Two-stage with shadow overlay", training: v4_1, version: v4, temperature: 1.0, top_p: 0.95, tables: [ablation]}
  v4_2: {name: v4.2, label: "Best model", training: v4_2, version: v4, temperature: 1.0, top_p: 0.95, tables: [ablation, architecture], arch: fast_vlm}
  # The best model sampled without the description grammar, as the paper generated: what
  # constrained decoding adds (every other row generates under the grammar).
  v4_2_free: {name: v4.2 free, label: "Best model, unconstrained decoding", training: v4_2, version: v4, temperature: 1.0, top_p: 0.95, tables: [ablation], constrained: false}


# Rows that learn nothing, scored the same way on the same test sets (one `baseline@<key>` stage).
baselines:
  classical: {name: classical, label: "Classical skeletonisation (no learning)", method: classical, version: v4, tables: [ablation]}
  prior: {name: prior, label: "Most common training skeleton", method: prior, version: v4, tables: [ablation]}

# Evaluation of every row (stages evaluate@<row> and baseline@<key>): the five test sets of the
# row's version and its held-out ones, the first `max_images` images of each (null: all 100),
# `samples` generations per image with the row's temperature and top-p. A whole test set is one
# batch: each image is encoded once, and rows that have ended leave the batch between rounds of
# generation (21 images a second on one core, benchmarks/RESULTS-eval-speed.md). `workers`
# processes of one thread each share a row's parts (a seed's model on a test set): the files
# are the same as one process's.
evaluate:
  test_sets: [line, overlay, sketch, sketch_overlay, scan]
  # Held-out test sets: scored and reported beside the test sets (count and score), but left
  # out of the overall means, which stay the paper's five. freehand is drawn by a pipeline of
  # its own that no training set uses (docs/descriptions.md).
  held_out: [freehand]
  max_images: null
  samples: 1
  workers: 2
  batch_size: 100
  # The longest training description is 209 tokens of the tiny model's tokenizer (v3/v4).
  max_new_tokens: 320
  seed: 0
  # One thread: the tiny model's matrices are too small to share, and with two threads a busy
  # machine made generation 30 times slower (10 images: 1.6 s against 49 s at load 7).
  num_threads: 1
  # Generate under the description grammar of the row's version (sketch2minsurf/grammar.py):
  # keys in order, an N x N mirrored 0/1/2 matrix, arrays of exactly N numbers, so every text
  # that ends within max_new_tokens parses. A row's `constrained` overrides it (v4_2_free).
  constrained: true
  # The grammar's bounds: node count (the subjects have 3-16 nodes), |coordinate| and size below
  # the integer limits (camera-frame coordinates lie within about +-3).
  grammar: {min_nodes: 2, max_nodes: 16, coordinate_limit: 10, size_limit: 10}
  # The score's interval over the test images in the tables, and the paired intervals of the
  # claims: scipy.stats.bootstrap with a fixed seed, so the same scores give the same interval.
  bootstrap: {resamples: 9999, confidence: 0.95, seed: 0, method: BCa}
  # Block style: DVC rewrites params.yaml for `dvc exp run -S` and would write the URI unquoted
  # into a flow mapping, where its colon breaks the file.
  tracking:
    uri: "sqlite:///mlruns/mlflow.db"
    artifacts: mlruns/artifacts
    experiment: s2ms-eval

# Surfaces from the predictions (stage decode_predictions@<row>): each distinct parsed skeleton of
# a row is decoded once with these decoder settings; `max_skeletons` caps them (null: all).
decode_predictions:
  # With every test image (600 predictions a row) decoding each distinct skeleton would take
  # about 10 minutes a row (about 1.4 s a skeleton); `max_skeletons` decodes the sheet's, then the
  # test sets' in turn (the first distinct skeleton of each set, then the second, ...), so the
  # rates sample every test set alike. null decodes all.
  max_skeletons: 40
  # Processes that decode side by side (each skeleton alone in one: the same lines as one process).
  workers: 2
  sheet_count: 8
  decoder: {}
  # Repair skeletons the decoder refuses (fill missing sizes, shrink sizes that do not fit,
  # separate crossing pipes, merge or spread coincident nodes) and record every change in
  # surfaces.jsonl; the scores stay those of the unrepaired prediction. false: decode as predicted.
  repair: true

# The tables (stage report), rebuilt from the MLflow store alone.
report:
  tables: [ablation, architecture]

# The paper's claims, measured by the report stage on the same current runs (reports/claims.md,
# sketch2minsurf/report/claims.py): "row a scores `direction` (higher or lower) than row b" on
# `metric` (default score), each image averaged over `test_sets` (default evaluate.test_sets) and
# the row's training seeds, with the paired bootstrap interval (evaluate.bootstrap) of a - b over
# the images. `margin`: a claim that a change costs little holds when a is no more than `margin`
# below b. Each pair differs in one setting where the rows allow it; `note` says what else differs.
claims:
  sampling_diversity:
    claim: "Higher sampling diversity (temperature 1.0, top-p 0.95) beats the baseline's (0.1, 0.5)"
    a: v1_1
    b: v1_0
    note: "One training (v1_0's seeds) sampled two ways."
  extended_training:
    claim: "Training longer (900 steps) does worse than 600 steps (overfitting)"
    a: v1_2
    b: v1_1
    direction: lower
    note: "The paper reads v1.2's drop as overfitting. Compared with v1.1, which samples as v1.2 does; v1.0 differs in sampling too."
  early_stop:
    claim: "Stopping early (300 steps) does worse than 600 steps"
    a: v2_0
    b: v1_1
    direction: lower
    note: "The table has no 600-step row on v2's data that samples as v2.0 does: v1.1 also differs in dataset version (v1's prompt)."
  step_by_step_prompt:
    claim: "The step-by-step prompt raises topological similarity"
    a: v2_1
    b: v2_0
    metric: topology_similarity
    note: "The paper's pair (0.541 -> 0.598); v2.1 also trains twice as many steps as v2.0."
  step_by_step_prompt_small_data:
    claim: "The step-by-step prompt's gain in topological similarity holds on half the data"
    a: v3_0
    b: v2_2
    metric: topology_similarity
    note: "Only the prompt differs (half the data, 600 steps, both)."
  half_data:
    claim: "Half the training data costs little (the score stays within 0.02)"
    a: v2_2
    b: v2_0
    direction: higher
    margin: 0.02
    note: "Half the data at 600 steps against all of it at 300 steps: the rows the paper's v2.2 follows. v3.0 against v2.1 is the same change with the step-by-step prompt."
  multimodal:
    claim: "Shaded images beside the line drawing (v3 data) raise the score"
    a: v3_1
    b: v3_0
    note: "The paper's pair (0.360 -> 0.611); v3.0 trains on half the data, and v3 changes the frame and encoding too."
  shadow_overlay:
    claim: "The shadow overlay input adds a little over line + shaded images"
    a: v3_2
    b: v3_1
  two_stage_line:
    claim: "Two-stage training (S2MS loss) beats single-stage on v3 data"
    a: v4_0
    b: v3_1
  two_stage_overlay:
    claim: "Two-stage training (S2MS loss) beats single-stage on the shadow overlay"
    a: v4_1
    b: v3_2
    note: "Stage two's beta 1.0."
  s2ms_loss:
    claim: "The two-stage S2MS loss beats single-stage plain cross-entropy at equal steps (the best model)"
    a: v4_2
    b: v3_2
    note: "Both 600 steps (here 60), v4 data; stage two's beta 1.6."
  grammar:
    claim: "Generating under the description grammar beats unconstrained sampling"
    a: v4_2
    b: v4_2_free
    note: "Not the paper's: this project's constrained decoding, on the best model's training."
  arch_fast_vlm:
    claim: "Two-stage (+Reward) beats single-stage: fast_vlm (the default model)"
    a: v4_2
    b: v3_2
    table: architecture
