# Prefect deployments of the pipeline (docs/orchestration.md). The flows run the DVC stages of dvc.yaml;
# nothing here repeats the DAG. Deploy from the repository root of the checkout the workers run in:
#
#   prefect work-pool create s2ms-process --type process
#   prefect --no-prompt deploy --name default   # --all adds the GPU nightly schedule
#   prefect worker start --pool s2ms-process
#   prefect deployment run train-eval/default
#
# scripts/prefect_local.sh does all of it against a server on 127.0.0.1. There is no `pull`
# section on purpose: `prefect deploy` then records the directory it ran in as the flows' working
# directory, which is right for a worker on the same machine. A worker elsewhere (the GPU node)
# deploys from its own checkout, or gets a git_clone pull step here (docs/orchestration.md).
name: sketch2minsurf
prefect-version: 3.9.8

build: null
push: null

deployments:
  # The whole pipeline: subjects, renders, datasets, and every later stage of dvc.yaml.
  - name: default
    entrypoint: flows/train_eval.py:train_eval
    description: >-
      Run the DVC pipeline as its graph (dvc repro per stage, each after its own dependencies) and
      publish the summary and ablation table. Not Ready until a worker polls pool s2ms-process:
      scripts/prefect_local.sh worker, or prefect worker start --pool s2ms-process.
    tags: [sketch2minsurf, cpu]
    parameters:
      targets: null
      params_overlay: null
      parallel: 1
    work_pool:
      name: s2ms-process
      job_variables: {}
    schedules: []

  # Nightly re-evaluation of the chosen rows on a GPU node, with the GPU profile merged into
  # params.yaml. The pool's worker runs on that node: `prefect worker start --pool s2ms-gpu`.
  - name: gpu-nightly
    entrypoint: flows/reevaluate.py:reevaluate
    description: >-
      Re-run evaluation, decoding of predictions and the report for the given rows on the GPU
      profile. Not Ready until a worker on the GPU node polls pool s2ms-gpu:
      prefect worker start --pool s2ms-gpu.
    tags: [sketch2minsurf, gpu]
    parameters:
      rows: [v4_2]
      params_overlay: params.gpu.yaml
    work_pool:
      name: s2ms-gpu
      job_variables:
        env:
          CUDA_VISIBLE_DEVICES: "0"
          OMP_NUM_THREADS: "8"
    schedules:
      - cron: "30 2 * * *"
        timezone: UTC
        active: true
