"""``s2ms predict``: one sketch through the tiny model; bad input is one line and exit 2."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from sketch2minsurf.cli import app
from sketch2minsurf.description import describe
from sketch2minsurf.evaluation.cli import write_prediction
from sketch2minsurf.skeleton import Skeleton

from .conftest import bar_skeleton, draw

runner = CliRunner()


@pytest.fixture(scope="module")
def sketch(tmp_path_factory):
    path = tmp_path_factory.mktemp("sketch") / "bar.png"
    draw(bar_skeleton()).save(path)
    return path


def _error(result) -> str:
    assert result.exit_code == 2, result.output
    err = result.stderr.strip()
    assert err.startswith("error: ") and "\n" not in err
    return err


def test_predict_runs_the_model_and_reports_unparsable_output(tiny_model_dir, train_dir, sketch, tmp_path):
    # The tiny test model has random weights: its text does not parse, which is one line, with the text kept.
    r = runner.invoke(app, ["predict", str(sketch), "--model", str(tiny_model_dir), "--adapter", str(train_dir),
                            "-o", str(tmp_path / "out"), "--max-new-tokens", "8"])
    assert "did not parse" in _error(r)
    assert (tmp_path / "out" / "description.txt").is_file() and not (tmp_path / "out" / "skeleton.json").exists()


@pytest.mark.parametrize("args, says", [
    (["missing.png"], "no such image file"),
    (["{sketch}", "--version", "v9"], "unknown dataset version"),
    (["{sketch}", "--decode"], "give an output folder with -o"),
    (["{sketch}", "--prompt", "Nope"], "unknown prompt"),
    (["{sketch}", "--adapter", "{tmp}"], "neither a LoRA adapter folder"),
    (["{tmp}/not.png"], "not a readable image"),
])
def test_bad_input_is_one_line(args, says, tiny_model_dir, sketch, tmp_path):
    (tmp_path / "not.png").write_text("text")
    args = [a.format(sketch=sketch, tmp=tmp_path) for a in args]
    r = runner.invoke(app, ["predict", *args, "--model", str(tiny_model_dir)])
    assert says in _error(r)


def test_not_a_model_folder_is_one_line(sketch, tmp_path):
    r = runner.invoke(app, ["predict", str(sketch), "--model", str(tmp_path)])
    assert "not a model folder" in _error(r)


def test_a_parsed_prediction_is_written_and_decoded(tmp_path):
    truth = bar_skeleton()
    res = write_prediction(describe(truth, "v4"), "v4", tmp_path, decode=True)
    got = Skeleton.load(tmp_path / "skeleton.json")
    assert got.n_nodes == 2 and got.n_edges == 1 and res["status"] == "ok"
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["solid"]["watertight"] and (tmp_path / "surface.ply").is_file()
    with pytest.raises(ValueError, match="relative frame"):
        write_prediction(describe(truth, "v1"), "v1", tmp_path / "v1", decode=True)


def test_a_refused_prediction_is_repaired_for_its_surface_and_kept_as_predicted(tmp_path):
    # two pipes crossing at the origin: the decoder refuses them as predicted
    cross = Skeleton([(-0.6, 0, 0), (0.6, 0, 0), (0, -0.6, 0), (0, 0.6, 0)], [0.1] * 4, [(0, 1), (2, 3)],
                     ["solid", "solid"])
    text = describe(cross, "v4")
    with pytest.raises(ValueError, match="did not decode: pipes of edge 0"):
        write_prediction(text, "v4", tmp_path / "off", decode=True, repair=False)
    res = write_prediction(text, "v4", tmp_path / "on", decode=True)
    report = json.loads((tmp_path / "on" / "report.json").read_text())
    assert [a["action"] for a in report["repair"]] == ["separate_pipes"] and res["repair"] == report["repair"]
    assert report["edge_manifold"] and report["solid"]["watertight"]
    assert Skeleton.load(tmp_path / "on" / "skeleton.json") == cross  # the model's skeleton, unrepaired
