# The data part of the DAG (SPEC section 8). Every path lives here; stage code takes paths as
# arguments. Commands call `python`: run `dvc repro` with the project's .venv active
# (`source .venv/bin/activate`, or PATH=.venv/bin:$PATH).
stages:
  subjects:
    cmd: python -m tasks.subjects --params params.yaml --out data/subjects
    deps:
      - tasks/subjects.py
      - tasks/_cli.py
      - sketch2minsurf/settings.py
      - sketch2minsurf/io.py
      - sketch2minsurf/subjects.py
      - sketch2minsurf/skeleton.py
      - sketch2minsurf/decoder/pipes.py
      - sketch2minsurf/decoder/config.py
      - sketch2minsurf/render/camera.py
    params:
      - subjects
    outs:
      - data/subjects

  renders:
    cmd: python -m tasks.renders --params params.yaml --subjects data/subjects --out data/renders
    deps:
      - tasks/renders.py
      - tasks/subjects.py
      - tasks/_cli.py
      - sketch2minsurf/settings.py
      - sketch2minsurf/io.py
      - sketch2minsurf/skeleton.py
      - sketch2minsurf/render
      - sketch2minsurf/decoder
      - sketch2minsurf/frames.py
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
        - tasks/subjects.py
        - tasks/_cli.py
        - sketch2minsurf/settings.py
        - sketch2minsurf/io.py
        - sketch2minsurf/skeleton.py
        - sketch2minsurf/description.py
        - sketch2minsurf/frames.py
        - data/renders
      params:
        - dataset.common
        - dataset.versions.${key}
        - sketch2minsurf/prompts.py:
            - ${item.prompt}
      outs:
        - data/datasets/${key}

  # The tiny default VLM, pretrained from scratch on every version's training set.
  base_model:
    cmd: >-
      python -m tasks.pretrain --params params.yaml
      --datasets data/datasets/v1 data/datasets/v2 data/datasets/v3 data/datasets/v4
      --renders data/renders --out data/models/tiny
    deps:
      - tasks/pretrain.py
      - tasks/subjects.py
      - tasks/_cli.py
      - sketch2minsurf/settings.py
      - sketch2minsurf/models
      - sketch2minsurf/training/data.py
      - data/datasets/v1
      - data/datasets/v2
      - data/datasets/v3
      - data/datasets/v4
      - data/renders
    params:
      - base_model
    outs:
      - data/models/tiny

  # One row's LoRA fine-tuning with the `train` section as it stands; the evaluation part of the
  # DAG can add `train@<row>` stages with `--row <row>` (see train_rows in params.yaml).
  train:
    cmd: >-
      python -m tasks.train --params params.yaml --base-model data/models/tiny
      --dataset data/datasets/${train.version} --renders data/renders --out data/train/default
    deps:
      - tasks/train.py
      - tasks/_cli.py
      - sketch2minsurf/training
      - sketch2minsurf/models
      - sketch2minsurf/scoring.py
      - sketch2minsurf/metrics.py
      - sketch2minsurf/description.py
      - data/models/tiny
      - data/datasets/${train.version}
      - data/renders
    params:
      - train
    outs:
      - data/train/default
