# The data part of the DAG (docs/pipeline.md). Every path lives here; stage code takes paths as
# arguments. Commands call `python`: run `dvc repro` with the project's .venv active
# (`source .venv/bin/activate`, or PATH=.venv/bin:$PATH).
# Stages that read rendered images depend on data/renders/index.jsonl, which records the SHA-256
# of every image, rather than on the data/renders folder: any change to an image changes the
# index, and DVC does not walk ~20,000 files once per stage (a no-op `dvc repro` gets faster).
# The code deps (tasks/, sketch2minsurf/) are each stage's real imports and the report's deps are
# every metrics file below: both are generated, `python -m tasks._deps --write` rewrites them after
# a module is moved or a row is added (tests/pipeline/test_deps.py fails until then).
stages:
  subjects:
    cmd: python -m tasks.subjects --params params.yaml --out data/subjects
    deps:
      - tasks/subjects.py
      - tasks/_cli.py
      - sketch2minsurf/__init__.py
      - sketch2minsurf/_lazy.py
      - sketch2minsurf/decoder/__init__.py
      - sketch2minsurf/decoder/build.py
      - sketch2minsurf/decoder/checks.py
      - sketch2minsurf/decoder/config.py
      - sketch2minsurf/decoder/pipes.py
      - sketch2minsurf/decoder/relax.py
      - sketch2minsurf/frames.py
      - sketch2minsurf/io.py
      - sketch2minsurf/progress.py
      - sketch2minsurf/render/__init__.py
      - sketch2minsurf/render/camera.py
      - sketch2minsurf/render/freehand.py
      - sketch2minsurf/render/lines.py
      - sketch2minsurf/render/raster.py
      - sketch2minsurf/render/styles.py
      - sketch2minsurf/settings.py
      - sketch2minsurf/skeleton.py
      - sketch2minsurf/subjects.py
    params:
      - subjects
    outs:
      - data/subjects

  renders:
    cmd: python -m tasks.renders --params params.yaml --subjects data/subjects --out data/renders
    deps:
      - tasks/renders.py
      - tasks/_cli.py
      - sketch2minsurf/__init__.py
      - sketch2minsurf/_lazy.py
      - sketch2minsurf/decoder/__init__.py
      - sketch2minsurf/decoder/build.py
      - sketch2minsurf/decoder/checks.py
      - sketch2minsurf/decoder/config.py
      - sketch2minsurf/decoder/pipes.py
      - sketch2minsurf/decoder/relax.py
      - sketch2minsurf/frames.py
      - sketch2minsurf/io.py
      - sketch2minsurf/progress.py
      - sketch2minsurf/render/__init__.py
      - sketch2minsurf/render/camera.py
      - sketch2minsurf/render/freehand.py
      - sketch2minsurf/render/lines.py
      - sketch2minsurf/render/raster.py
      - sketch2minsurf/render/styles.py
      - sketch2minsurf/settings.py
      - sketch2minsurf/skeleton.py
      - data/subjects
    params:
      - renders
    outs:
      - data/renders

  dataset:
    foreach: ${dataset.versions}
    do:
      cmd: >-
        python -m tasks.dataset --version ${key} --params params.yaml
        --renders data/renders --out data/datasets/${key}
      deps:
        - tasks/dataset.py
        - tasks/_cli.py
        - sketch2minsurf/__init__.py
        - sketch2minsurf/description.py
        - sketch2minsurf/frames.py
        - sketch2minsurf/io.py
        - sketch2minsurf/progress.py
        - sketch2minsurf/settings.py
        - sketch2minsurf/skeleton.py
        - data/renders/index.jsonl
      params:
        - dataset.common
        - dataset.versions.${key}
        - sketch2minsurf/prompts.py:
            - ${item.prompt}
      outs:
        - data/datasets/${key}

  # The base models: the tiny default VLM and the other tiny architectures, pretrained from
  # scratch on every version's training set, or a link to a local VLM folder (base_models.<key>.path).
  base_model:
    foreach: ${base_models}
    do:
      cmd: >-
        python -m tasks.pretrain --params params.yaml --model ${key}
        --datasets data/datasets/v1 data/datasets/v2 data/datasets/v3 data/datasets/v4
        --renders data/renders --out data/models/${key}
      deps:
        - tasks/pretrain.py
        - tasks/_cli.py
        - sketch2minsurf/__init__.py
        - sketch2minsurf/description.py
        - sketch2minsurf/frames.py
        - sketch2minsurf/io.py
        - sketch2minsurf/models/__init__.py
        - sketch2minsurf/models/hub.py
        - sketch2minsurf/models/load.py
        - sketch2minsurf/models/node_tokens.py
        - sketch2minsurf/models/processor.py
        - sketch2minsurf/models/tiny.py
        - sketch2minsurf/models/tokenizer.py
        - sketch2minsurf/progress.py
        - sketch2minsurf/prompts.py
        - sketch2minsurf/settings.py
        - sketch2minsurf/skeleton.py
        - sketch2minsurf/training/__init__.py
        - sketch2minsurf/training/augment.py
        - sketch2minsurf/training/data.py
        - sketch2minsurf/training/heatmap.py
        - sketch2minsurf/training/pretrain.py
        - data/datasets/v1
        - data/datasets/v2
        - data/datasets/v3
        - data/datasets/v4
        - data/renders/index.jsonl
      params:
        - base_model
        - base_models.${key}
      outs:
        - data/models/${key}

  # One training per train_rows entry (LoRA, single- or two-stage S2MS), shared by the table rows
  # that evaluate it.
  train:
    foreach: ${train_rows}
    do:
      cmd: >-
        python -m tasks.train --params params.yaml --row ${key} --base-model data/models/${item.base_model}
        --dataset data/datasets/${item.version} --renders data/renders --out data/train/${key}
      deps:
        - tasks/train.py
        - tasks/_cli.py
        - sketch2minsurf/__init__.py
        - sketch2minsurf/description.py
        - sketch2minsurf/frames.py
        - sketch2minsurf/io.py
        - sketch2minsurf/metrics.py
        - sketch2minsurf/models/__init__.py
        - sketch2minsurf/models/hub.py
        - sketch2minsurf/models/load.py
        - sketch2minsurf/models/node_tokens.py
        - sketch2minsurf/models/processor.py
        - sketch2minsurf/models/tiny.py
        - sketch2minsurf/models/tokenizer.py
        - sketch2minsurf/progress.py
        - sketch2minsurf/prompts.py
        - sketch2minsurf/scoring.py
        - sketch2minsurf/settings.py
        - sketch2minsurf/skeleton.py
        - sketch2minsurf/training
        - data/models/${item.base_model}
        - data/datasets/${item.version}
        - data/renders/index.jsonl
      params:
        - train
        - train_rows.${key}
      outs:
        - data/train/${key}

  # Each table row: batched generation on the five test sets of its version, parsed and scored
  # (docs/metrics.md), logged to MLflow (experiment s2ms-eval, one run per row).
  evaluate:
    foreach: ${rows}
    do:
      cmd: >-
        python -m tasks.evaluate --params params.yaml --row ${key} --train data/train/${item.training}
        --dataset data/datasets/${item.version} --renders data/renders --out data/eval/${key}
      deps:
        - tasks/evaluate.py
        - tasks/_cli.py
        - sketch2minsurf/__init__.py
        - sketch2minsurf/_lazy.py
        - sketch2minsurf/baselines.py
        - sketch2minsurf/description.py
        - sketch2minsurf/evaluation/__init__.py
        - sketch2minsurf/evaluation/evaluate.py
        - sketch2minsurf/evaluation/generate.py
        - sketch2minsurf/evaluation/params.py
        - sketch2minsurf/evaluation/provenance.py
        - sketch2minsurf/evaluation/tracking.py
        - sketch2minsurf/frames.py
        - sketch2minsurf/grammar.py
        - sketch2minsurf/intervals.py
        - sketch2minsurf/io.py
        - sketch2minsurf/metrics.py
        - sketch2minsurf/models/__init__.py
        - sketch2minsurf/models/hub.py
        - sketch2minsurf/models/load.py
        - sketch2minsurf/models/node_tokens.py
        - sketch2minsurf/models/processor.py
        - sketch2minsurf/models/tiny.py
        - sketch2minsurf/models/tokenizer.py
        - sketch2minsurf/progress.py
        - sketch2minsurf/prompts.py
        - sketch2minsurf/scoring.py
        - sketch2minsurf/settings.py
        - sketch2minsurf/skeleton.py
        - sketch2minsurf/training/__init__.py
        - sketch2minsurf/training/data.py
        - sketch2minsurf/training/params.py
        - sketch2minsurf/training/tracking.py
        - sketch2minsurf/workers.py
        - data/train/${item.training}
        - data/datasets/${item.version}
        - data/renders/index.jsonl
      params:
        - evaluate
        - rows.${key}
      outs:
        - data/eval/${key}/predictions.jsonl
        # the other training seeds' predictions (empty for a row of one seed)
        - data/eval/${key}/seed_predictions.jsonl
        - data/eval/${key}/run.json:
            cache: false
        # per test set; the headline numbers are data/metrics/<row>.json (decode_predictions)
        - data/eval/${key}/metrics.json:
            cache: false
        # each image's metrics per seed and test set: what the claims' paired intervals resample
        - data/eval/${key}/image_scores.json:
            cache: false

  # The rows that learn nothing (classical skeletonisation, the most common training skeleton),
  # scored the same way; their predictions' surfaces are decoded in the same stage.
  baseline:
    foreach: ${baselines}
    do:
      cmd: >-
        python -m tasks.baseline --params params.yaml --baseline ${key}
        --dataset data/datasets/${item.version} --renders data/renders --out data/eval/${key}
        --headline data/metrics/${key}.json
      deps:
        - tasks/baseline.py
        - tasks/_cli.py
        - sketch2minsurf/__init__.py
        - sketch2minsurf/_lazy.py
        - sketch2minsurf/baselines.py
        - sketch2minsurf/decoder/__init__.py
        - sketch2minsurf/decoder/api.py
        - sketch2minsurf/decoder/build.py
        - sketch2minsurf/decoder/checks.py
        - sketch2minsurf/decoder/config.py
        - sketch2minsurf/decoder/export.py
        - sketch2minsurf/decoder/pipes.py
        - sketch2minsurf/decoder/preview.py
        - sketch2minsurf/decoder/relax.py
        - sketch2minsurf/decoder/repair.py
        - sketch2minsurf/decoder/shell.py
        - sketch2minsurf/description.py
        - sketch2minsurf/evaluation/__init__.py
        - sketch2minsurf/evaluation/evaluate.py
        - sketch2minsurf/evaluation/generate.py
        - sketch2minsurf/evaluation/headline.py
        - sketch2minsurf/evaluation/params.py
        - sketch2minsurf/evaluation/provenance.py
        - sketch2minsurf/evaluation/sheets.py
        - sketch2minsurf/evaluation/surfaces.py
        - sketch2minsurf/evaluation/tracking.py
        - sketch2minsurf/frames.py
        - sketch2minsurf/grammar.py
        - sketch2minsurf/intervals.py
        - sketch2minsurf/io.py
        - sketch2minsurf/metrics.py
        - sketch2minsurf/models/__init__.py
        - sketch2minsurf/models/hub.py
        - sketch2minsurf/models/load.py
        - sketch2minsurf/models/node_tokens.py
        - sketch2minsurf/models/processor.py
        - sketch2minsurf/models/tiny.py
        - sketch2minsurf/models/tokenizer.py
        - sketch2minsurf/progress.py
        - sketch2minsurf/prompts.py
        - sketch2minsurf/render/__init__.py
        - sketch2minsurf/render/camera.py
        - sketch2minsurf/render/freehand.py
        - sketch2minsurf/render/lines.py
        - sketch2minsurf/render/raster.py
        - sketch2minsurf/render/styles.py
        - sketch2minsurf/scoring.py
        - sketch2minsurf/settings.py
        - sketch2minsurf/skeleton.py
        - sketch2minsurf/subjects.py
        - sketch2minsurf/training/__init__.py
        - sketch2minsurf/training/data.py
        - sketch2minsurf/training/params.py
        - sketch2minsurf/training/tracking.py
        - sketch2minsurf/workers.py
        - data/datasets/${item.version}
        - data/renders/index.jsonl
      params:
        - evaluate
        - decode_predictions
        - baselines.${key}
      outs:
        - data/eval/${key}/predictions.jsonl
        - data/eval/${key}/run.json:
            cache: false
        - data/eval/${key}/surfaces/surfaces.jsonl
        - data/eval/${key}/surfaces/sheet.png
        - data/eval/${key}/surfaces/meshes
        - data/eval/${key}/metrics.json:
            cache: false
        - data/eval/${key}/image_scores.json:
            cache: false
        - data/eval/${key}/surfaces/summary.json:
            cache: false
      metrics:
        - data/metrics/${key}.json:
            cache: false

  # The surfaces of every row's parsed predictions: edge-manifold and watertight shares, decode
  # failures, and a comparison sheet logged to the row's MLflow run.
  decode_predictions:
    foreach: ${rows}
    do:
      cmd: >-
        python -m tasks.decode_predictions --params params.yaml --row ${key} --eval data/eval/${key}
        --dataset data/datasets/${item.version} --out data/surfaces/${key} --headline data/metrics/${key}.json
      deps:
        - tasks/decode_predictions.py
        - tasks/_cli.py
        - sketch2minsurf/__init__.py
        - sketch2minsurf/_lazy.py
        - sketch2minsurf/decoder/__init__.py
        - sketch2minsurf/decoder/api.py
        - sketch2minsurf/decoder/build.py
        - sketch2minsurf/decoder/checks.py
        - sketch2minsurf/decoder/config.py
        - sketch2minsurf/decoder/export.py
        - sketch2minsurf/decoder/pipes.py
        - sketch2minsurf/decoder/preview.py
        - sketch2minsurf/decoder/relax.py
        - sketch2minsurf/decoder/repair.py
        - sketch2minsurf/decoder/shell.py
        - sketch2minsurf/description.py
        - sketch2minsurf/evaluation/__init__.py
        - sketch2minsurf/evaluation/headline.py
        - sketch2minsurf/evaluation/sheets.py
        - sketch2minsurf/evaluation/surfaces.py
        - sketch2minsurf/evaluation/tracking.py
        - sketch2minsurf/frames.py
        - sketch2minsurf/io.py
        - sketch2minsurf/progress.py
        - sketch2minsurf/render/__init__.py
        - sketch2minsurf/render/camera.py
        - sketch2minsurf/render/freehand.py
        - sketch2minsurf/render/lines.py
        - sketch2minsurf/render/raster.py
        - sketch2minsurf/render/styles.py
        - sketch2minsurf/settings.py
        - sketch2minsurf/skeleton.py
        - sketch2minsurf/subjects.py
        - sketch2minsurf/training/__init__.py
        - sketch2minsurf/training/tracking.py
        - sketch2minsurf/workers.py
        - data/eval/${key}/predictions.jsonl
        - data/eval/${key}/run.json
        - data/eval/${key}/metrics.json
        - data/datasets/${item.version}
      params:
        - decode_predictions
      outs:
        - data/surfaces/${key}/surfaces.jsonl
        - data/surfaces/${key}/sheet.png
        - data/surfaces/${key}/meshes
        - data/surfaces/${key}/summary.json:
            cache: false
      metrics:
        - data/metrics/${key}.json:
            cache: false

  # The ablation and architecture tables, rebuilt from the MLflow store alone (Markdown, LaTeX,
  # bar charts), and the paper's claims measured on the same runs (claims.md, claims.json), all
  # logged as the artifacts of one report run. The store is not a DVC file, so the report depends
  # on every row's metrics files (the numbers the store holds) and per-image scores: `dvc status`
  # calls the report stale whenever a row changed.
  report:
    cmd: python -m tasks.report --params params.yaml --out reports
    deps:
      - tasks/report.py
      - tasks/_cli.py
      - sketch2minsurf/__init__.py
      - sketch2minsurf/_lazy.py
      - sketch2minsurf/evaluation/__init__.py
      - sketch2minsurf/evaluation/provenance.py
      - sketch2minsurf/intervals.py
      - sketch2minsurf/io.py
      - sketch2minsurf/metrics.py
      - sketch2minsurf/progress.py
      - sketch2minsurf/report/__init__.py
      - sketch2minsurf/report/build.py
      - sketch2minsurf/report/claims.py
      - sketch2minsurf/report/render.py
      - sketch2minsurf/report/state.py
      - sketch2minsurf/report/store.py
      - sketch2minsurf/report/table.py
      - sketch2minsurf/settings.py
      - sketch2minsurf/skeleton.py
      - sketch2minsurf/training/__init__.py
      - sketch2minsurf/training/tracking.py
      - data/eval/v1_0/run.json
      - data/eval/v1_1/run.json
      - data/eval/v1_2/run.json
      - data/eval/v2_0/run.json
      - data/eval/v2_1/run.json
      - data/eval/v2_2/run.json
      - data/eval/v3_0/run.json
      - data/eval/v3_1/run.json
      - data/eval/v3_2/run.json
      - data/eval/v4_0/run.json
      - data/eval/v4_1/run.json
      - data/eval/v4_2/run.json
      - data/eval/v4_2_free/run.json
      - data/eval/v1_0/metrics.json
      - data/eval/v1_1/metrics.json
      - data/eval/v1_2/metrics.json
      - data/eval/v2_0/metrics.json
      - data/eval/v2_1/metrics.json
      - data/eval/v2_2/metrics.json
      - data/eval/v3_0/metrics.json
      - data/eval/v3_1/metrics.json
      - data/eval/v3_2/metrics.json
      - data/eval/v4_0/metrics.json
      - data/eval/v4_1/metrics.json
      - data/eval/v4_2/metrics.json
      - data/eval/v4_2_free/metrics.json
      - data/eval/v1_0/image_scores.json
      - data/eval/v1_1/image_scores.json
      - data/eval/v1_2/image_scores.json
      - data/eval/v2_0/image_scores.json
      - data/eval/v2_1/image_scores.json
      - data/eval/v2_2/image_scores.json
      - data/eval/v3_0/image_scores.json
      - data/eval/v3_1/image_scores.json
      - data/eval/v3_2/image_scores.json
      - data/eval/v4_0/image_scores.json
      - data/eval/v4_1/image_scores.json
      - data/eval/v4_2/image_scores.json
      - data/eval/v4_2_free/image_scores.json
      - data/metrics/classical.json
      - data/metrics/prior.json
      - data/eval/classical/run.json
      - data/eval/prior/run.json
      - data/eval/classical/metrics.json
      - data/eval/prior/metrics.json
      - data/eval/classical/image_scores.json
      - data/eval/prior/image_scores.json
      - data/eval/classical/surfaces/summary.json
      - data/eval/prior/surfaces/summary.json
      - data/metrics/v1_0.json
      - data/metrics/v1_1.json
      - data/metrics/v1_2.json
      - data/metrics/v2_0.json
      - data/metrics/v2_1.json
      - data/metrics/v2_2.json
      - data/metrics/v3_0.json
      - data/metrics/v3_1.json
      - data/metrics/v3_2.json
      - data/metrics/v4_0.json
      - data/metrics/v4_1.json
      - data/metrics/v4_2.json
      - data/metrics/v4_2_free.json
      - data/surfaces/v1_0/summary.json
      - data/surfaces/v1_1/summary.json
      - data/surfaces/v1_2/summary.json
      - data/surfaces/v2_0/summary.json
      - data/surfaces/v2_1/summary.json
      - data/surfaces/v2_2/summary.json
      - data/surfaces/v3_0/summary.json
      - data/surfaces/v3_1/summary.json
      - data/surfaces/v3_2/summary.json
      - data/surfaces/v4_0/summary.json
      - data/surfaces/v4_1/summary.json
      - data/surfaces/v4_2/summary.json
      - data/surfaces/v4_2_free/summary.json
    params:
      - report
      - claims
      - evaluate.tracking
      - evaluate.test_sets
      - evaluate.held_out
      - evaluate.bootstrap
    outs:
      - reports:
          cache: false
plots:
  - training v1_0:
      template: linear
      x: step
      y:
        data/train/v1_0/single/curves.csv:
          - loss
          - accuracy
      title: 'train@v1_0: loss and accuracy'
  - training v1_2:
      template: linear
      x: step
      y:
        data/train/v1_2/single/curves.csv:
          - loss
          - accuracy
      title: 'train@v1_2: loss and accuracy'
  - training v2_0:
      template: linear
      x: step
      y:
        data/train/v2_0/single/curves.csv:
          - loss
          - accuracy
      title: 'train@v2_0: loss and accuracy'
  - training v2_1:
      template: linear
      x: step
      y:
        data/train/v2_1/single/curves.csv:
          - loss
          - accuracy
      title: 'train@v2_1: loss and accuracy'
  - training v2_2:
      template: linear
      x: step
      y:
        data/train/v2_2/single/curves.csv:
          - loss
          - accuracy
      title: 'train@v2_2: loss and accuracy'
  - training v3_0:
      template: linear
      x: step
      y:
        data/train/v3_0/single/curves.csv:
          - loss
          - accuracy
      title: 'train@v3_0: loss and accuracy'
  - training v3_1:
      template: linear
      x: step
      y:
        data/train/v3_1/single/curves.csv:
          - loss
          - accuracy
      title: 'train@v3_1: loss and accuracy'
  - training v3_2:
      template: linear
      x: step
      y:
        data/train/v3_2/single/curves.csv:
          - loss
          - accuracy
      title: 'train@v3_2: loss and accuracy'
  - training v4_0:
      template: linear
      x: step
      y:
        data/train/v4_0/stage1/curves.csv:
          - loss
          - accuracy
        data/train/v4_0/stage2/curves.csv:
          - loss
          - accuracy
      title: 'train@v4_0: loss and accuracy'
  - training v4_1:
      template: linear
      x: step
      y:
        data/train/v4_1/stage1/curves.csv:
          - loss
          - accuracy
        data/train/v4_1/stage2/curves.csv:
          - loss
          - accuracy
      title: 'train@v4_1: loss and accuracy'
  - training v4_2:
      template: linear
      x: step
      y:
        data/train/v4_2/stage1/curves.csv:
          - loss
          - accuracy
        data/train/v4_2/stage2/curves.csv:
          - loss
          - accuracy
      title: 'train@v4_2: loss and accuracy'
  - score per row:
      template: bar_horizontal
      x: score
      y:
        reports/scores.csv: row
      title: Evaluation Score per row (report)
