# The data part of the DAG (SPEC section 8). Every path lives here; stage code takes paths as
# arguments. Commands call `python`: run `dvc repro` with the project's .venv active
# (`source .venv/bin/activate`, or PATH=.venv/bin:$PATH).
stages:
  subjects:
    cmd: python -m tasks.subjects --params params.yaml --out data/subjects
    deps:
      - tasks/subjects.py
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
