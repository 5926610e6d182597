"""dvc.yaml's code deps are the stages' real imports, and the report depends on every metrics file.

The project's own dvc.yaml is checked against what ``tasks._deps`` computes from the code; the
tool itself is checked on a small made-up project (function-local, relative, lazy and
type-checking imports) and on a dvc.yaml whose comments and data deps must survive a rewrite.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest
import yaml

from tasks import _deps
from tasks._deps import WRITE_COMMAND, code_deps, describe, stale, write

ROOT = Path(__file__).resolve().parents[2]


def test_dvc_yaml_code_deps_are_the_stages_imports():
    bad = stale(ROOT)
    assert not bad, ("dvc.yaml lists stale deps (a module was moved, added or no longer imported, or a row "
                     f"changed); run `{WRITE_COMMAND}` and commit dvc.yaml:\n" + "\n".join(map(describe, bad)))


def test_the_report_depends_on_every_metrics_file_dvc_knows():
    # The tool expands foreach stages itself; DVC's own resolution must give the same files.
    from flows.dag import read_stages

    stages = read_stages(ROOT)
    metrics = {m for s in stages if s.name != "report" for m in s.metrics}
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    report = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]["report"]["deps"]
    data = {d for d in report if d.startswith("data/")}
    assert metrics <= data
    # dvc metrics show lists one small headline file per row; the per-test-set files are report deps too
    assert metrics == {f"data/metrics/{k}.json" for k in (*params["rows"], *params["baselines"])}
    for row in params["rows"]:
        assert {f"data/eval/{row}/metrics.json", f"data/surfaces/{row}/summary.json", f"data/eval/{row}/run.json"} <= data
    for key in params["baselines"]:
        assert {f"data/eval/{key}/metrics.json", f"data/eval/{key}/surfaces/summary.json"} <= data
    upstream = next(s for s in stages if s.name == "report").upstream
    assert {f"decode_predictions@{r}" for r in params["rows"]} <= set(upstream)


def test_no_stage_depends_on_a_module_it_never_imports():
    deps = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    listed = {name: (st.get("do", st)["deps"]) for name, st in deps.items()}
    assert not [n for n, d in listed.items() if "tasks/subjects.py" in d and n != "subjects"]
    for name in ("subjects", "renders", "dataset", "base_model", "train", "evaluate", "baseline",
                 "decode_predictions", "report"):
        assert "sketch2minsurf/settings.py" in listed[name], name  # every stage reads params through it
    # The dataset stages track prompts.py by the prompt they name (params), not as code.
    assert "sketch2minsurf/prompts.py" not in listed["dataset"]


def _project(root: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(textwrap.dedent(text))
    return root


MINI = {
    "tasks/_cli.py": "from sketch2minsurf.settings import read\n",
    "tasks/a.py": """
        from tasks._cli import read
        def main():
            from sketch2minsurf.lazy import heavy   # function-local, through a lazy table
            from sketch2minsurf import sub
            return heavy, sub
        """,
    "tasks/b.py": "import sketch2minsurf.whole.one\nfrom sketch2minsurf.whole import two\n",
    "sketch2minsurf/__init__.py": "",
    "sketch2minsurf/settings.py": "import yaml\n",
    "sketch2minsurf/unused.py": "",
    "sketch2minsurf/lazy/__init__.py": """
        from sketch2minsurf._lazy import lazy_getattr
        _LAZY = {"heavy": "impl", "other": "never"}
        __getattr__ = lazy_getattr(__name__, _LAZY)
        """,
    "sketch2minsurf/_lazy.py": "",
    "sketch2minsurf/lazy/impl.py": """
        from typing import TYPE_CHECKING
        from ..settings import read
        if TYPE_CHECKING:
            from sketch2minsurf.unused import Thing
        """,
    "sketch2minsurf/lazy/never.py": "",
    "sketch2minsurf/sub.py": "",
    "sketch2minsurf/whole/__init__.py": "",
    "sketch2minsurf/whole/one.py": "from . import two\n",
    "sketch2minsurf/whole/two.py": "",
}


def test_imports_are_read_transitively_with_local_relative_and_lazy_ones(tmp_path):
    root = _project(tmp_path, MINI)
    assert code_deps("tasks.a", root) == [
        "tasks/a.py", "tasks/_cli.py", "sketch2minsurf/__init__.py", "sketch2minsurf/_lazy.py",
        "sketch2minsurf/lazy/__init__.py", "sketch2minsurf/lazy/impl.py", "sketch2minsurf/settings.py",
        "sketch2minsurf/sub.py"]
    # A subpackage imported whole is one folder dep.
    assert code_deps("tasks.b", root) == ["tasks/b.py", "sketch2minsurf/__init__.py", "sketch2minsurf/whole"]
    assert code_deps("tasks.a", root, exclude=["sketch2minsurf/sub.py"])[-1] == "sketch2minsurf/settings.py"


DVC_YAML = """\
# A comment at the top.
stages:
  # The first stage.
  one:
    cmd: python -m tasks.a --out data/one
    deps:
      - tasks/a.py
      - sketch2minsurf/unused.py   # stale
      - data/input  # kept, with its comment
    outs:
      - data/one
  many:
    foreach: ${rows}
    do:
      cmd: >-
        python -m tasks.b --row ${key}
        --out data/many/${key}
      deps:
        - data/one
      metrics:
        - data/many/${key}/metrics.json:
            cache: false
  report:
    cmd: python -m tasks.b --out reports
    deps:
      - data/many
    outs:
      - reports
"""


def test_write_changes_only_the_generated_lines(tmp_path, capsys):
    root = _project(tmp_path, MINI)
    (root / "dvc.yaml").write_text(DVC_YAML)
    (root / "params.yaml").write_text("rows: {r1: {}, r2: {}}\n")
    assert _deps.main(["--check", "--root", str(root)]) == 1
    err = capsys.readouterr().err
    assert "one: missing" in err and "not needed sketch2minsurf/unused.py" in err and WRITE_COMMAND in err
    assert write(root) == ["one", "many", "report"]
    text = (root / "dvc.yaml").read_text()
    assert "# stale" not in text  # the dropped dep's comment goes with it
    for line in ("# A comment at the top.", "  # The first stage.", "      - data/input  # kept, with its comment", "        - data/one",
                 "      cmd: >-", "            cache: false"):
        assert line + "\n" in text, line
    got = yaml.safe_load(text)["stages"]
    assert got["one"]["deps"] == code_deps("tasks.a", root) + ["data/input"]
    assert got["many"]["do"]["deps"] == code_deps("tasks.b", root) + ["data/one"]
    assert got["report"]["deps"] == code_deps("tasks.b", root) + ["data/many/r1/metrics.json",
                                                                  "data/many/r2/metrics.json"]
    assert stale(root) == [] and _deps.main(["--check", "--root", str(root)]) == 0
    assert write(root) == [] and (root / "dvc.yaml").read_text() == text  # a second write is a no-op


def test_the_project_dvc_yaml_reads_and_writes_back_unchanged(tmp_path):
    import io

    text = (ROOT / "dvc.yaml").read_text()
    y = _deps.round_trip_yaml()
    buf = io.StringIO()
    y.dump(y.load(text), buf)
    assert buf.getvalue() == text


def test_a_command_the_tool_cannot_read_is_one_line(tmp_path, capsys):
    root = _project(tmp_path, MINI)
    (root / "dvc.yaml").write_text("stages:\n  x:\n    cmd: bash run.sh\n")
    (root / "params.yaml").write_text("{}\n")
    assert _deps.main(["--check", "--root", str(root)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: dvc.yaml stage x") and "python -m" in err[0]
    with pytest.raises(_deps.DepsError, match="no project module 'tasks.gone'"):
        code_deps("tasks.gone", root)
