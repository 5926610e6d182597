"""Prefect tasks shared by the flows: read the DAG, run one DVC stage, summarise, publish.

Each task is small and does one thing; the flows in ``train_eval.py`` and ``reevaluate.py`` only
choose which stages to run. Retries are given where I/O can fail and nowhere else: ``dvc pull`` /
``dvc push`` (remote storage) and a stage that could not start because another ``dvc`` held the
repository lock. A stage whose own code fails is not retried: training for minutes again to hit
the same bug would only hide it.
"""

from __future__ import annotations

import re
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import yaml
from prefect import get_run_logger, task
from prefect.artifacts import create_markdown_artifact
from prefect.cache_policies import NO_CACHE

from flows.dag import (
    REPORT_STAGES,
    DagError,
    Stage,
    apply_params_overlay,
    dvc_command,
    dvc_env,
    in_role,
    is_lock_error,
    read_stages,
    repro_outcome,
)

TAIL_LINES = 40  # lines of a stage's output kept in the log and in an error
_BAR = re.compile(r"\d+%\|")  # a tqdm progress line
_EXC = re.compile(r"^[A-Za-z_][\w.]*(Error|Exception|Interrupt)\b")  # a traceback's last line


class StageFailed(RuntimeError):
    """A ``dvc repro`` of one stage exited non-zero."""


class DvcLockBusy(RuntimeError):
    """Another ``dvc`` process held the repository lock; worth a retry."""


@dataclass(frozen=True)
class StageRun:
    """What one ``dvc repro -s`` did."""

    stage: str
    outcome: str  # ran | restored | unchanged | failed | skipped
    seconds: float


def _dvc(root: str, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(dvc_command(*args), cwd=root, env=dvc_env(), capture_output=True, text=True)


def _tail(text: str, n: int = TAIL_LINES) -> str:
    return "\n".join(text.rstrip().splitlines()[-n:])


def _no_bars(text: str) -> str:
    """The output without progress-bar lines, which say nothing once the stage is done."""
    return "\n".join(ln for ln in text.splitlines() if not _BAR.search(ln) and ln.strip())


def _retry_on_lock(task, task_run, state) -> bool:  # noqa: ANN001 - Prefect's callback shape
    """Retry a stage only when dvc could not take the repository lock."""
    try:
        state.result()
    except DvcLockBusy:
        return True
    except Exception:  # noqa: BLE001 - any other failure is the stage's own and final
        return False
    return False


@task(cache_policy=NO_CACHE)
def load_stages(root: str) -> list[Stage]:
    """Read the stage graph from DVC, in run order."""
    stages = read_stages(root)
    get_run_logger().info("DVC pipeline: %s", " -> ".join(s.name for s in stages))
    return stages


@task(cache_policy=NO_CACHE)
def overlay_params(root: str, overlay: str, allow_unsafe: bool = False) -> None:
    """Merge a params overlay (e.g. the GPU profile) into params.yaml (see ``apply_params_overlay``
    for what ``allow_unsafe`` lets through)."""
    apply_params_overlay(root, overlay, allow_unsafe=allow_unsafe)
    get_run_logger().info("merged %s into params.yaml", overlay)


@task(cache_policy=NO_CACHE, retries=3, retry_delay_seconds=[10, 30, 90])
def dvc_pull(root: str) -> None:
    """Fetch cached stage outputs from the configured DVC remote."""
    res = _dvc(root, "pull", "--allow-missing")
    if res.returncode != 0:
        raise RuntimeError(f"dvc pull failed: {_tail(res.stderr or res.stdout, 3)}")


@task(cache_policy=NO_CACHE, retries=3, retry_delay_seconds=[10, 30, 90])
def dvc_push(root: str) -> None:
    """Upload the run's outputs to the configured DVC remote."""
    res = _dvc(root, "push")
    if res.returncode != 0:
        raise RuntimeError(f"dvc push failed: {_tail(res.stderr or res.stdout, 3)}")


@task(
    cache_policy=NO_CACHE,
    retries=2,
    retry_delay_seconds=[5, 20],
    retry_condition_fn=_retry_on_lock,
    task_run_name="dvc repro {stage}",
)
def repro_stage(root: str, stage: str, force: bool = False) -> StageRun:
    """Run one DVC stage (``dvc repro -s``); DVC skips it when nothing it depends on changed."""
    log = get_run_logger()
    args = ["repro", "--single-item", stage] + (["--force"] if force else [])
    t0 = time.perf_counter()
    res = _dvc(root, *args)
    secs = round(time.perf_counter() - t0, 2)
    out = res.stdout + res.stderr
    if res.returncode != 0:
        if is_lock_error(out):
            raise DvcLockBusy(f"dvc repro {stage}: another dvc process holds the repository lock (retried; "
                              "wait for it to finish, or remove .dvc/tmp/lock if no dvc is running)")
        log.error("dvc repro %s failed after %.1f s:\n%s", stage, secs, _tail(out))
        # The stage's own one-line error (the stages print "error: ...") says more than DVC's.
        lines = [ln.strip() for ln in out.splitlines() if ln.strip()]
        last = next((ln for ln in reversed(lines) if ln.lower().startswith("error:") and "failed to reproduce" not in ln),
                    None) or next((ln for ln in reversed(lines) if _EXC.match(ln)), lines[-1] if lines else "no output")
        raise StageFailed(f"stage {stage!r} failed (dvc exit {res.returncode}): {last.strip()} "
                          f"- fix it and run again (dvc repro {stage} shows the full output)")
    outcome = repro_outcome(stage, out)
    log.info("%s: %s in %.1f s", stage, outcome, secs)
    if outcome == "ran":
        log.info("last lines of %s:\n%s", stage, _tail(_no_bars(out), 12))
    return StageRun(stage, outcome, secs)


def run_in_order(root: str, plan: Sequence[Stage], force: set[str] = frozenset()) -> list[StageRun]:
    """Run ``plan`` stage by stage; after a failure, the rest are recorded as skipped.

    One at a time on purpose: ``dvc repro`` holds the repository lock, and on two cores a stage
    that fans out (renders) already uses both. Returns the runs; the failure, if any, is raised
    by the caller after the summary is published.
    """
    runs: list[StageRun] = []
    failed = False
    for s in plan:
        if failed:
            runs.append(StageRun(s.name, "skipped", 0.0))
            continue
        state = repro_stage(root, s.name, force=s.name in force, return_state=True)
        if state.is_completed():
            runs.append(state.result())
        else:
            runs.append(StageRun(s.name, "failed", 0.0))
            failed = True
    return runs


def _md_cell(x: Any) -> str:
    return str(x).replace("|", "\\|").replace("\n", " ")


@task(cache_policy=NO_CACHE)
def summarize(root: str, plan: Sequence[Stage], runs: Sequence[StageRun]) -> str:
    """Markdown: stage outcomes, ``dvc metrics show`` and the params the stages used."""
    outs = {s.name: s.outs for s in plan}
    lines = ["## Pipeline run", "", "| stage | outcome | seconds | outputs |", "|---|---|---:|---|"]
    for r in runs:
        lines.append(f"| {_md_cell(r.stage)} | {r.outcome} | {r.seconds:.1f} | {_md_cell(', '.join(outs.get(r.stage, ())))} |")
    res = _dvc(root, "metrics", "show", "--md")
    # With no metrics files dvc prints a header without rows: that is "none yet", not a table.
    metrics = res.stdout.strip() if res.returncode == 0 and len(res.stdout.strip().splitlines()) > 2 else ""
    lines += ["", "## Metrics (`dvc metrics show`)", "", metrics or "_No metrics files in the pipeline yet._"]
    lines += ["", "## Params (as recorded in `dvc.lock`)", "", "```yaml", _locked_params(root).rstrip(), "```"]
    return "\n".join(lines) + "\n"


def _locked_params(root: str) -> str:
    """The params sections the stages were run with, deduplicated, as YAML."""
    lock = Path(root) / "dvc.lock"
    if not lock.is_file():
        return "# no dvc.lock yet"
    data = yaml.safe_load(lock.read_text(encoding="utf-8")) or {}
    merged: dict[str, Any] = {}
    for st in (data.get("stages") or {}).values():
        for _file, sections in (st.get("params") or {}).items():
            if _file == "params.yaml":
                merged.update(sections)
    # Flow style for the innermost mappings and lists keeps a section to a few lines.
    return yaml.safe_dump(merged, sort_keys=False, width=100, default_flow_style=None) if merged else "# no params recorded"


def report_markdown(root: str, stages: Sequence[Stage]) -> dict[str, str]:
    """The report stages' Markdown outputs by artifact key: ``ablation.md`` is ``ablation-table``."""
    found: dict[str, str] = {}
    for s in in_role(stages, REPORT_STAGES):
        for out in s.outs:
            p = Path(root) / out
            files = sorted(p.rglob("*.md")) if p.is_dir() else [p] if p.suffix == ".md" else []
            for f in files:
                key = "".join(c if c.isalnum() else "-" for c in f.stem.lower()).strip("-") + "-table"
                if f.is_file() and key not in found:
                    found[key] = f.read_text(encoding="utf-8")
    return found


@task(cache_policy=NO_CACHE)
def publish(root: str, stages: Sequence[Stage], summary: str, flow: str) -> list[str]:
    """Publish the report's tables (once a report stage wrote them) and the run summary as artifacts."""
    keys = []
    for key, table in report_markdown(root, stages).items():
        create_markdown_artifact(key=key, markdown=table, description=f"{flow}: {key.replace('-', ' ')}")
        keys.append(key)
    create_markdown_artifact(key="pipeline-summary", markdown=summary, description=f"{flow}: stage outcomes, metrics, params")
    keys.append("pipeline-summary")
    return keys


def finish(runs: Sequence[StageRun]) -> dict[str, str]:
    """Outcome per stage; raises when a stage failed, so the flow run ends FAILED."""
    bad = [r.stage for r in runs if r.outcome == "failed"]
    if bad:
        skipped = [r.stage for r in runs if r.outcome == "skipped"]
        raise StageFailed(f"stage {bad[0]!r} failed" + (f"; not run: {', '.join(skipped)}" if skipped else "")
                          + " (see that task's log)")
    return {r.stage: r.outcome for r in runs}


__all__ = [
    "DagError",
    "StageFailed",
    "StageRun",
    "load_stages",
    "overlay_params",
    "dvc_pull",
    "dvc_push",
    "repro_stage",
    "run_in_order",
    "summarize",
    "publish",
    "finish",
]
