"""Every stage reads params.yaml through one helper (tasks._cli.read_params): bad files give one
line on stderr and exit status 2, never a traceback, whichever stage reads them."""

from __future__ import annotations

import pytest

import tasks.decode_predictions
import tasks.evaluate
import tasks.subjects
import tasks.train
from tasks._cli import load_section, read_params

STAGES = {
    "subjects": (tasks.subjects.main, ["--out", "o"]),
    "evaluate": (tasks.evaluate.main, ["--row", "r", "--train", "t", "--dataset", "d", "--renders", "r", "--out", "o"]),
    "train": (tasks.train.main, ["--base-model", "m", "--dataset", "d", "--renders", "r", "--out", "o"]),
    "decode_predictions": (tasks.decode_predictions.main, ["--row", "r", "--eval", "e", "--out", "o"]),
}


@pytest.mark.parametrize("stage", sorted(STAGES))
@pytest.mark.parametrize(
    "text, says",
    [
        (None, "no such params file"),
        ("subjects: {seed: 1\nrenders: [", "not valid YAML at line"),
        ("- a list\n- of things\n", "must be a mapping of sections"),
        ("other: {}\n", "section; add one"),
    ],
)
def test_bad_params_files_are_one_line_and_exit_2(stage, text, says, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "params.yaml"
    if text is not None:
        path.write_text(text)
    main, args = STAGES[stage]
    assert main(["--params", str(path), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and says in err[0], err
    if says == "section; add one":
        assert f"no '{stage}' section" in err[0]
    assert not (tmp_path / "o").exists()


def test_sections_read_back(tmp_path):
    path = tmp_path / "params.yaml"
    path.write_text("a: {x: 1}\nb:\n")
    assert read_params(path, "a", "b") == {"a": {"x": 1}, "b": None}
    assert load_section(path, "a") == {"x": 1} and load_section(path, "b") == {}
    with pytest.raises(ValueError, match="no 'c' section"):
        read_params(path, "a", "c")
    path.write_text("")
    assert read_params(path) == {}
