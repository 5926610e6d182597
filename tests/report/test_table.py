"""``s2ms table`` and the ``report`` stage against a real MLflow SQLite store."""

from __future__ import annotations

import functools
import json
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from sketch2minsurf.cli import app
from sketch2minsurf.report import publish_markdown
from sketch2minsurf.report.render import latex_escape

from .conftest import PARAMS, REPO, TEST_SETS, all_keys, contract_tags, params, parse_markdown

runner = CliRunner()
HEADLINE = {"Evaluation Score": "score", "Connection Acc": "connect_acc", "Position Acc": "position_acc",
            "Topological Sim": "topology_similarity", "NodeNum Acc": "node_num_acc", "Node-size Acc": "nodesize_acc",
            "Parse-failure rate": "parse_failure_rate", "Manifold rate": "manifold_rate",
            "Watertight rate": "watertight_rate"}


def table(store, experiment, *args):
    r = runner.invoke(app, ["table", "--params", str(PARAMS), "--tracking-uri", store.uri,
                            "--experiment", experiment, *map(str, args)])
    return r


def one_line_error(result) -> str:
    assert result.exit_code == 2, (result.stdout, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    return lines[0]


@pytest.fixture(scope="module")
def built(store, full_experiment, tmp_path_factory):
    name, logged = full_experiment
    out = tmp_path_factory.mktemp("reports")
    r = table(store, name, "--out", out)
    assert r.exit_code == 0, r.stderr
    return r.stdout, out, logged


@functools.cache
def _label(key):
    p = params()
    row = p["rows"].get(key) or p["baselines"][key]
    return f"{row['label']} ({row['name']})"


def test_ablation_matches_the_logged_numbers_in_the_paper_order(built):
    stdout, out, logged = built
    headers, cells, _ = parse_markdown(stdout, "Model setting")
    p = params()
    want = [k for k in all_keys() if "ablation" in (p["rows"].get(k) or p["baselines"].get(k))["tables"]]
    assert [c[0] for c in cells] == [_label(k) for k in want]  # rows in params (= paper) order, baselines last
    assert headers[:4] == ["Model setting", "Training stage", "Training steps", "Evaluation Score"]
    for key, row in zip(want, cells):
        _, metrics = logged[key]
        for h, m in HEADLINE.items():
            cell = row[headers.index(h)]
            if m not in metrics:
                assert cell == "—", (key, h)
            else:
                assert float(cell) == pytest.approx(metrics[m], abs=5e-4), (key, h)
        assert float(row[headers.index("Score ±std")].lstrip("±")) == pytest.approx(metrics["score_std"], abs=5e-4)
    # The files are what was printed.
    assert stdout == (out / "ablation.md").read_text() + "\n" + (out / "architectures.md").read_text()


def test_training_columns_and_missing_decode_metrics(built):
    stdout, _, _ = built
    headers, cells, _ = parse_markdown(stdout, "Model setting")
    by = {c[0]: dict(zip(headers, c)) for c in cells}
    for key, stage in (("v1_0", "Single"), ("v1_2", "Single"), ("v4_2", "Two-stage")):
        steps = contract_tags(key)[1]["steps"]  # single.steps, or stage1 + stage2
        assert (by[_label(key)]["Training stage"], by[_label(key)]["Training steps"]) == (stage, str(steps))
    for k in ("classical", "prior"):
        assert (by[_label(k)]["Training stage"], by[_label(k)]["Training steps"]) == ("—", "—")
    assert by[_label("v1_1")]["Manifold rate"] == by[_label("v1_1")]["Watertight rate"] == "—"


def test_best_value_per_column_is_bold(built):
    stdout, _, _ = built
    headers, cells, bold = parse_markdown(stdout, "Model setting")
    for h, m in HEADLINE.items():
        j = headers.index(h)
        vals = [float(c[j]) if c[j] != "—" else None for c in cells]
        best = (min if m == "parse_failure_rate" else max)(v for v in vals if v is not None)
        assert [b[j] for b in bold] == [v == best for v in vals], h
        assert any(b[j] for b in bold)
    assert not any(b[headers.index("Score ±std")] for b in bold)


def test_per_test_set_detail(built):
    stdout, _, logged = built
    headers, cells, _ = parse_markdown(stdout[stdout.index("per test set"):], "Model setting")
    assert headers[1:1 + len(TEST_SETS)] == list(TEST_SETS) and headers[1 + len(TEST_SETS)] == "Overall"
    for row in cells:
        key = next(k for k in all_keys() if _label(k) == row[0])
        for j, s in enumerate(TEST_SETS, 1):
            assert float(row[j]) == pytest.approx(logged[key][1][f"score.{s}"], abs=5e-4)


def test_architecture_table_groups_single_before_two_stage(built):
    stdout, out, logged = built
    text = (out / "architectures.md").read_text()
    headers, cells, bold = parse_markdown(text, "Model architecture")
    assert [(c[0], c[1]) for c in cells] == [
        ("fast_vlm", "v3.2"), ("fast_vlm (+Reward)", "v4.2"),
        ("qwen2_vl", "qwen2_vl single"), ("qwen2_vl (+Reward)", "qwen2_vl two-stage"),
        ("qwen2_5_vl", "qwen2_5_vl single"), ("qwen2_5_vl (+Reward)", "qwen2_5_vl two-stage"),
        ("llava", "llava single"), ("llava (+Reward)", "llava two-stage")]
    j = headers.index("Evaluation Score")
    for g in range(4):  # bold is the better of each pair
        a, b = cells[2 * g][j], cells[2 * g + 1][j]
        assert [bold[2 * g][j], bold[2 * g + 1][j]] == [float(a) >= float(b), float(b) >= float(a)]
    assert "\\midrule" in (out / "architectures.tex").read_text().split("\\midrule", 1)[1]  # rule between groups


def test_files_json_tex_png(built):
    _, out, logged = built
    rep = json.loads((out / "report.json").read_text())
    assert {r["row"]: r["run_id"] for r in rep["rows"]} == {k: v[0] for k, v in logged.items()}
    assert rep["tables"]["ablation"][0] == "v1_0" and rep["tables"]["ablation"][-2:] == ["classical", "prior"]
    assert {s["reason"] for s in rep["skipped_runs"]} == {"run FAILED (row v2_0)"}
    tex = (out / "ablation.tex").read_text()
    assert "\\toprule" in tex and "\\bottomrule" in tex and "\\textbf{" in tex
    assert "& ---" in tex and "$\\pm$" in tex  # baselines' training cells, the spread
    from PIL import Image

    for stem in ("ablation", "architectures"):
        with Image.open(out / f"{stem}.png") as im:
            im.verify()
            assert im.format == "PNG" and im.size[0] > 400 and im.size[1] > 200
    assert publish_markdown(out).startswith((out / "ablation.md").read_text())


def test_rerun_of_a_row_gives_one_line(store):
    name = "s2ms-eval-rerun"
    old, _ = store.log_row(name, "v1_0", seed=1)
    store.log_row(name, "v4_2", seed=2)
    new, new_metrics = store.log_row(name, "v1_0", seed=3)  # the older run still active
    for _ in range(2):
        r = table(store, name, "--table", "ablation")
        assert r.exit_code == 0, r.stderr
        headers, cells, _ = parse_markdown(r.stdout, "Model setting")
        assert [c[0] for c in cells] == [_label("v1_0"), _label("v4_2")]
        assert float(cells[0][headers.index("Evaluation Score")]) == pytest.approx(new_metrics["score"], abs=5e-4)
        assert ("older active run" in r.stderr) == (store.client.get_run(old).info.lifecycle_stage == "active")
        store.client.delete_run(old)  # second pass: the stage's own replace (older run deleted)


def test_latex_escapes_and_format_selection(store, tmp_path):
    name = "s2ms-eval-escape"
    store.log_row(name, "v1_0", overrides={"s2ms.label": "50% of A&B #1 under_score", "s2ms.name": "v_1"})
    store.log_row(name, "v4_2")
    r = table(store, name, "--out", tmp_path, "--format", "tex", "--table", "ablation")
    assert r.exit_code == 0, r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ablation.tex", "report.json", "scores.csv"]
    tex = (tmp_path / "ablation.tex").read_text()
    assert r"50\% of A\&B \#1 under\_score (v\_1)" in tex
    assert latex_escape(r"a\b{c}~^") == r"a\textbackslash{}b\{c\}\textasciitilde{}\textasciicircum{}"
    assert "50% of A&B #1 under_score (v_1)" in r.stdout  # Markdown keeps the text as is


def test_empty_or_missing_store_is_one_line_exit_2(store, tmp_path):
    missing = f"sqlite:///{tmp_path}/none/mlflow.db"
    r = runner.invoke(app, ["table", "--tracking-uri", missing, "--experiment", "s2ms-eval", "--params", str(tmp_path / "x.yaml")])
    line = one_line_error(r)
    assert "'s2ms-eval'" in line and "dvc repro" in line
    assert not (tmp_path / "none").exists()  # reading never creates a store
    store.log_run("s2ms-eval-empty", {"s2ms.kind": "training"}, {}, {"loss": 1.0})
    for exp in ("s2ms-eval-empty", "no-such-experiment"):
        line = one_line_error(table(store, exp))
        assert repr(exp) in line and "dvc repro" in line
    store.log_row("s2ms-eval-archonly", "llava_single")
    line = one_line_error(table(store, "s2ms-eval-archonly", "--table", "ablation"))
    assert "ablation" in line and "s2ms.tables" in line
    r = table(store, "s2ms-eval-archonly", "--out", tmp_path / "rep")  # all tables: the empty one is a note
    assert r.exit_code == 0 and "no evaluation run is tagged for the ablation table" in r.stderr
    assert not (tmp_path / "rep" / "ablation.md").exists() and (tmp_path / "rep" / "architectures.md").is_file()


def test_bad_options_are_one_line(store, full_experiment):
    name, _ = full_experiment
    assert "--table" in one_line_error(table(store, name, "--table", "results"))
    assert "--out" in one_line_error(table(store, name, "--format", "png"))


def test_report_stage_cli(tmp_path):
    """``python -m tasks.report`` as DVC calls it: params-relative store; an empty one exits 2."""
    p = params()
    p["evaluate"]["tracking"]["uri"] = "sqlite:///mlruns/mlflow.db"
    (tmp_path / "params.yaml").write_text(json.dumps(p))
    r = subprocess.run([sys.executable, "-m", "tasks.report", "--params", str(tmp_path / "params.yaml"),
                        "--out", str(tmp_path / "reports")], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and str(tmp_path / "mlruns" / "mlflow.db") in lines[0] and "dvc repro" in lines[0]
    assert not (tmp_path / "reports").exists()


def test_report_stage_writes_every_file(store, full_experiment, tmp_path):
    from tasks.report import make_report

    name, _ = full_experiment
    result = make_report(PARAMS, tmp_path, tracking_uri=store.uri, experiment=name)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [f"{s}.{e}" for s in ("ablation", "architectures") for e in ("md", "tex", "png")]
        + ["claims.json", "claims.md", "report.json", "scores.csv"])
    assert len(result["files"]) == 10
    # The fixture's runs hold no per-image scores: every claim is named, as not measured.
    claims = json.loads((tmp_path / "claims.json").read_text())
    assert {c["verdict"] for c in claims["claims"]} == {"not measured"} and len(claims["claims"]) == len(params()["claims"])
    assert publish_markdown(tmp_path).endswith((tmp_path / "claims.md").read_text())
    # The report run: its files, and no row of the tables.
    from mlflow.tracking import MlflowClient

    run = MlflowClient(store.uri).get_run(result["report_run"])
    assert run.data.tags["s2ms.kind"] == "report" and "claims.md" in {a.path for a in MlflowClient(store.uri).list_artifacts(
        result["report_run"])}
    scores = (tmp_path / "scores.csv").read_text().splitlines()
    assert scores[0] == "row,name,score" and [ln.split(",")[0] for ln in scores[1:]] == list(all_keys())
    with pytest.raises(ValueError, match="report stage"):
        publish_markdown(tmp_path / "nothing")


def test_bold_ties_and_uniform_columns():
    from sketch2minsurf.report.table import Column, Table

    t = Table("t", "t", [Column("a", "a", best="max"), Column("b", "b", best="min"), Column("c", "c", best="max")],
              rows=[[0.5, 0.1, 0.0], [0.5004, 0.2, 0.0], [0.1, None, 0.0]], row_keys=["x", "y", "z"])
    assert t.bold() == [[True, True, False], [True, False, False], [False, False, False]]
    g = Table("g", "g", [Column("a", "a", best="max")], rows=[[0.2], [0.3], [0.9], [0.1]], row_keys=list("wxyz"),
              groups=[0, 0, 1, 1], bold_scope="group")
    assert g.bold() == [[False], [True], [True], [False]]


def test_broken_params_file_is_one_line(tmp_path):
    # `s2ms table` reads params.yaml with the stages' reader: a syntax error is one line, exit 2.
    bad = tmp_path / "params.yaml"
    bad.write_text("evaluate: {tracking: [\n")
    err = one_line_error(runner.invoke(app, ["table", "--params", str(bad)]))
    assert "not valid YAML at line" in err and str(bad) in err


def test_only_runs_of_the_current_params_make_the_table(store, tmp_path):
    """One table, one state: a run made by other params (a quick profile's row) is stale and left
    out, a row without a run and a run of a row params.yaml does not name are both named, and
    the rows follow params.yaml whatever order the runs were logged in."""
    import yaml

    from sketch2minsurf.evaluation.provenance import PARAMS_HASH

    name = "s2ms-eval-state"
    store.log_row(name, "v4_2", seed=1)
    store.log_row(name, "v1_0", seed=2)
    stale, _ = store.log_row(name, "v3_2", seed=3, overrides={PARAMS_HASH: "0123456789abcdef"})
    gone, _ = store.log_row(name, "v1_0", overrides={"s2ms.row": "v9_9", PARAMS_HASH: "x"})
    out = tmp_path / "reports"
    r = table(store, name, "--out", out)
    assert r.exit_code == 0, r.stderr
    _, cells, _ = parse_markdown(r.stdout, "Model setting")
    assert [c[0] for c in cells] == [_label("v1_0"), _label("v4_2")]  # params order, not logging order
    md = (out / "ablation.md").read_text()
    assert f"row v3_2: run {stale} is stale" in md and "the params give" in md
    assert f"run {gone} of row v9_9: params.yaml has no such row" in md
    assert "row v1_1: no evaluation run of the current params" in md
    report = json.loads((out / "report.json").read_text())
    assert [s["row"] for s in report["stale_rows"]] == ["v3_2"] and "v1_1" in report["missing_rows"]
    assert [r["row"] for r in report["rows"]] == ["v1_0", "v4_2"]
    # The same runs read against another state of the params: a changed row's run is stale too.
    changed = yaml.safe_load(PARAMS.read_text())
    changed["rows"]["v4_2"]["temperature"] = 0.5
    other = tmp_path / "params.yaml"
    other.write_text(yaml.safe_dump(changed, sort_keys=False))
    r = runner.invoke(app, ["table", "--params", str(other), "--tracking-uri", store.uri, "--experiment", name])
    assert r.exit_code == 0, r.stderr
    _, cells, _ = parse_markdown(r.stdout, "Model setting")
    assert [c[0] for c in cells] == [_label("v1_0")]
    assert "row v4_2" in r.stderr and "stale" in r.stderr
