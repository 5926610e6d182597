"""``s2ms studio``: bad options are one line and exit 2, before any server starts; the default model."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from sketch2minsurf.cli import app
from sketch2minsurf.studio.settings import StudioSettings, default_model

runner = CliRunner()


@pytest.mark.parametrize("args, says", [
    (["--version", "v1"], "relative frame"),
    (["--version", "v9"], "unknown version"),
    (["--model", "{tmp}/missing"], "no such folder"),
    (["--adapter", "{tmp}"], "--adapter needs --model"),
    (["--images", "{tmp}/missing"], "--images"),
])
def test_bad_options_are_one_line(args, says, tmp_path):
    r = runner.invoke(app, ["studio", *[a.format(tmp=tmp_path) for a in args]])
    assert r.exit_code == 2, r.output
    err = r.stderr.strip()
    assert err.startswith("error: ") and "\n" not in err and says in err


def test_the_default_model_is_the_best_rows_when_made(tmp_path):
    (tmp_path / "params.yaml").write_text(
        "train_rows:\n  v4_2: {base_model: tiny}\nrows:\n  v4_2: {training: v4_2}\n")
    assert default_model(tmp_path) == (None, None)  # not made yet: the studio starts without one
    (tmp_path / "data/models/tiny").mkdir(parents=True)
    (tmp_path / "data/models/tiny/config.json").write_text("{}")
    assert default_model(tmp_path) == (tmp_path / "data/models/tiny", None)
    (tmp_path / "data/train/v4_2").mkdir(parents=True)
    (tmp_path / "data/train/v4_2/train.json").write_text("{}")
    assert default_model(tmp_path) == (tmp_path / "data/models/tiny", tmp_path / "data/train/v4_2")


def test_settings_refuse_nonsense_limits(tmp_path):
    with pytest.raises(ValueError, match="decode_timeout"):
        StudioSettings(out_dir=tmp_path, decode_timeout=0)
    with pytest.raises(ValueError, match="workers"):
        StudioSettings(out_dir=tmp_path, workers=0)
