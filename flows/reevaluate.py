"""The ``reevaluate`` flow: evaluate given ablation rows again, then rebuild the report.

Meant for a scheduled run on a GPU node (``reevaluate/gpu-nightly`` in ``prefect.yaml``), where
``params_overlay`` selects the GPU profile. For each row it forces the evaluation stages of that
row (every group in ``EVALUATION_STAGES`` of ``flows/dag.py``, as ``<group>@<row>``) and the
report stages; anything upstream runs only if DVC finds it stale, as in ``dvc repro``. A pipeline
with no evaluation stage yet fails at once with a one-line message saying which stage is missing.
"""

from __future__ import annotations

from prefect import flow, get_run_logger

from flows.dag import REPORT_STAGES, evaluation_stages, in_role, reevaluation_plan, resolve_rows
from flows.steps import dvc_pull, dvc_push, finish, load_stages, overlay_params, publish, run_graph, summarize


@flow(name="reevaluate", log_prints=True)
def reevaluate(
    rows: list[str],
    params_overlay: str | None = None,
    repo: str = ".",
    pull: bool = False,
    push: bool = False,
    allow_unsafe_overlay: bool = False,
    parallel: int = 1,
) -> dict[str, str]:
    """Re-run evaluation (and decoding of predictions) for ``rows``, then the report.

    Parameters
    ----------
    rows : ablation rows, as the foreach keys of the evaluation stages (``v4_2``) or as
        the table's names (``v4.2``).
    params_overlay : a YAML file merged into ``params.yaml`` first (the GPU profile).
    repo : the repository root the stages run in.
    pull, push : fetch cached outputs from / upload outputs to the configured DVC remote.
    allow_unsafe_overlay : let the overlay turn ``trust_remote_code`` on or put more than plain
        names into stage commands (refused otherwise: ``flows.dag.check_overlay``).
    parallel : how many stage commands may run at once; independent stages (the datasets, the
        rows' trainings and evaluations) then run beside each other (``flows.steps.run_graph``).
    """
    log = get_run_logger()
    # 1. Fail at once, before touching params.yaml, when there is nothing to re-evaluate; the
    # DAG is read again after the overlay, which may change the rows (foreach over params).
    stages = load_stages(repo)
    evaluation_stages(stages)
    if params_overlay:
        overlay_params(repo, params_overlay, allow_unsafe_overlay)
        stages = load_stages(repo)
    # 2. The rows' evaluation stages and the report, forced; their upstream only if stale.
    rows = resolve_rows(repo, rows)
    plan, force = reevaluation_plan(stages, rows)
    if not in_role(stages, REPORT_STAGES):
        log.warning("dvc.yaml has no report stage yet (looked for %s); evaluating only", ", ".join(REPORT_STAGES))
    log.info("re-evaluating %s: forcing %s", ", ".join(rows), ", ".join(sorted(force)))
    # 3. Run, as in train-eval.
    if pull:
        dvc_pull(repo)
    runs = run_graph(repo, plan, force=force, parallel=parallel)
    if push and all(r.outcome != "failed" for r in runs):
        dvc_push(repo)
    publish(repo, stages, summarize(repo, plan, runs), "reevaluate")
    return finish(runs)


if __name__ == "__main__":
    import sys

    reevaluate(rows=sys.argv[1:])
