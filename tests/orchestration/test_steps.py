"""The stage task's retry rule against a real DVC lock: a stage that cannot take the repository
lock is retried, any other failure is not. No Prefect server: the task body runs with Prefect's
run logger disabled, and the retry condition is given real Prefect states."""

from __future__ import annotations

from pathlib import Path

import pytest
from prefect.logging import disable_run_logger
from prefect.states import Completed, Failed

from flows.steps import DvcLockBusy, StageFailed, _retry_on_lock, repro_stage

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


@pytest.mark.slow
def test_a_held_dvc_lock_is_the_retryable_failure(repo_copy: Path):
    import zc.lockfile

    (repo_copy / ".dvc" / "tmp").mkdir(parents=True, exist_ok=True)
    lock = zc.lockfile.LockFile(str(repo_copy / ".dvc" / "tmp" / "lock"))  # what a running dvc holds
    try:
        with disable_run_logger(), pytest.raises(DvcLockBusy, match="another dvc process holds the repository lock"):
            repro_stage.fn(str(repo_copy), "subjects")
    finally:
        lock.close()


def test_a_failing_stage_is_not_retried(repo_copy: Path):
    with disable_run_logger(), pytest.raises(StageFailed, match="stage 'nope' failed .dvc exit \\d+.: .*nope"):
        repro_stage.fn(str(repo_copy), "nope")


def test_retry_condition():
    assert _retry_on_lock(None, None, Failed(data=DvcLockBusy("busy"))) is True
    assert _retry_on_lock(None, None, Failed(data=StageFailed("stage 'x' failed"))) is False
    assert _retry_on_lock(None, None, Completed()) is False


def test_every_markdown_file_of_the_report_is_an_artifact(tmp_path: Path):
    """The report stage's tables and its claims: one artifact per Markdown file of `reports/`."""
    from flows.dag import Stage
    from flows.steps import report_markdown

    reports = tmp_path / "reports"
    reports.mkdir()
    for stem in ("ablation", "architectures", "claims"):
        (reports / f"{stem}.md").write_text(f"# {stem}\n")
    (reports / "claims.json").write_text("{}")
    found = report_markdown(str(tmp_path), [Stage("report", ("reports",), (), ())])
    assert found == {"ablation-table": "# ablation\n", "architectures-table": "# architectures\n",
                     "claims-table": "# claims\n"}
