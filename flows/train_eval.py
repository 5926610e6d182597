"""The ``train-eval`` flow: the whole DVC pipeline, stage by stage, as Prefect tasks.

The stages and their order come from DVC (``flows/dag.py``), so a stage added to ``dvc.yaml``
(training, evaluation, decoding of predictions, the report) is run here without a change to
this file. Each stage is one ``dvc repro --single-item`` task that waits on the tasks of its
own DVC dependencies, so the run's graph in the UI is DVC's DAG: DVC decides whether a stage is up
to date, Prefect adds the log, the retries where I/O can fail, the schedule and the work pool. At
the end the flow publishes Markdown artifacts: the ablation table once a report stage writes
one, and always a summary of stage outcomes, ``dvc metrics show`` and the params used.

Run it directly (``python -m flows.train_eval`` from the repository root) or through the ``train-eval/default``
deployment of ``prefect.yaml``.
"""

from __future__ import annotations

from prefect import flow, get_run_logger

from flows.dag import with_upstream
from flows.steps import dvc_pull, dvc_push, finish, load_stages, overlay_params, publish, run_graph, summarize


@flow(name="train-eval", log_prints=True)
def train_eval(
    targets: list[str] | None = None,
    params_overlay: str | None = None,
    repo: str = ".",
    pull: bool = False,
    push: bool = False,
    allow_unsafe_overlay: bool = False,
    parallel: int = 1,
) -> dict[str, str]:
    """Run the DVC pipeline (all of it, or ``targets`` and what they need) and publish a summary.

    Parameters
    ----------
    targets : stage names or foreach groups (``train``, ``evaluate@v4_2``); None runs every stage.
    params_overlay : a YAML file merged into ``params.yaml`` first (a profile, e.g. the GPU one).
    repo : the repository root the stages run in (relative to the worker's working directory).
    pull, push : fetch cached outputs from / upload outputs to the configured DVC remote.
    allow_unsafe_overlay : let the overlay turn ``trust_remote_code`` on or put more than plain
        names into stage commands (refused otherwise: ``flows.dag.check_overlay``).
    parallel : how many stage commands may run at once; independent stages (the datasets, the
        rows' trainings and evaluations) then run beside each other (``flows.steps.run_graph``).
    """
    log = get_run_logger()
    # 1. Profile, then the DAG as DVC sees it (the overlay may change which stages are stale).
    if params_overlay:
        overlay_params(repo, params_overlay, allow_unsafe_overlay)
    stages = load_stages(repo)
    plan = with_upstream(stages, targets) if targets else stages
    log.info("running %d of %d stages", len(plan), len(stages))
    # 2. Remote cache, stages in order, remote cache.
    if pull:
        dvc_pull(repo)
    runs = run_graph(repo, plan, parallel=parallel)
    if push and all(r.outcome != "failed" for r in runs):
        dvc_push(repo)
    # 3. Artifacts even when a stage failed: the summary says which one and what was not run.
    publish(repo, stages, summarize(repo, plan, runs), "train-eval")
    return finish(runs)


if __name__ == "__main__":
    train_eval()
