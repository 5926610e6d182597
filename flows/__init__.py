"""Prefect flows that orchestrate the DVC pipeline (docs/pipeline.md, docs/orchestration.md).

``dvc.yaml`` stays the one definition of the DAG and of every path: the flows read the stage
graph from DVC and run each stage with ``dvc repro``, adding retries where I/O can fail, logs,
schedules, work pools and a Markdown artifact. ``prefect.yaml`` at the repository root declares
the deployments. The domain library and the stage modules in ``tasks/`` know nothing of Prefect.
"""
