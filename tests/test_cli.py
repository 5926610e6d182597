"""``s2ms score``, ``parse`` and ``describe`` as a user runs them."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest
from typer.testing import CliRunner

from sketch2minsurf.cli import app
from sketch2minsurf.description import describe
from sketch2minsurf.skeleton import Skeleton

runner = CliRunner()


def run(*args: str):
    return runner.invoke(app, [str(a) for a in args])


def one_line_error(result) -> str:
    assert result.exit_code == 2, (result.stdout, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    return lines[0]


def test_single_files_score_one(ring_json):
    r = run("score", ring_json, ring_json)
    assert r.exit_code == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["mean"]["score"] == 1.0 and out["failures"] == 0
    assert out["samples"][0]["status"] == "ok"


def test_jsonl_batch_with_every_kind_of_prediction(tmp_path, ring_json):
    gt = Skeleton.load(ring_json)
    shifted = gt.with_positions(gt.positions + [0.0, 0.3, 0.0])
    preds = [
        gt.to_dict(),
        {"text": "Answer: " + describe(gt, "v1") + " (end)", "version": "v1"},
        {"text": describe(gt, "v4")[:-10], "version": "v4"},
        None,
        '{"adjacency": [[0, 1], [1, 0]], "x": [0, 1], "y": [0, 0], "z": [0, 0], "size": [0.1, -2]}',
        shifted.to_dict(),
    ]
    pred_file = tmp_path / "pred.jsonl"
    pred_file.write_text("\n".join(json.dumps(p) for p in preds) + "\n")
    gt_file = tmp_path / "gt.jsonl"
    gt_file.write_text("\n".join(json.dumps(gt.to_dict()) for _ in preds) + "\n")
    r = run("score", pred_file, gt_file)
    assert r.exit_code == 0, r.stderr
    out = json.loads(r.stdout)
    status = [s["status"] for s in out["samples"]]
    assert status[0] == "ok" and status[1] == "ok"
    assert status[2].startswith("parse_failed: truncated JSON")
    assert status[3] == "parse_failed: no prediction (null)"
    assert status[4].startswith("invalid: node 1: size must be >= 0")
    assert out["samples"][0]["score"] == 1.0
    # v1 has no sizes, so the relative-frame prediction scores 0.8 at best, and exactly that here.
    assert out["samples"][1]["score"] == pytest.approx(0.8)
    assert 0.0 < out["samples"][5]["score"] < 1.0
    assert out["failures"] == 3 and out["parse_failed"] == 2 and out["invalid"] == 1
    assert out["count"] == 6
    expected = sum(s["score"] for s in out["samples"]) / 6
    assert out["mean"]["score"] == pytest.approx(expected)


def test_bad_inputs_exit_2_with_one_line(tmp_path, ring_json):
    assert "no such file" in one_line_error(run("score", tmp_path / "nope.json", ring_json))
    bad_gt = tmp_path / "gt.json"
    bad_gt.write_text('{"nodes": [{"x": 0, "y": 0, "z": 0, "size": 0.1}], "edges": [{"source": 0, "target": 3, "type": "solid"}]}')
    msg = one_line_error(run("score", ring_json, bad_gt))
    assert "bad ground truth: edge 0: target 3 is out of range (1 node)" in msg
    no_size = tmp_path / "nosize.json"
    no_size.write_text('{"nodes": [{"x": 0, "y": 0, "z": 0}], "edges": []}')
    assert "ground truth node 0 has no size" in one_line_error(run("score", ring_json, no_size))
    not_json = tmp_path / "g.json"
    not_json.write_text("{")
    assert "not valid JSON" in one_line_error(run("score", ring_json, not_json))
    two = tmp_path / "two.jsonl"
    two.write_text("null\nnull\n")
    assert "2 predictions but" in one_line_error(run("score", two, ring_json))
    gap = tmp_path / "gap.jsonl"
    gap.write_text("null\n\nnull\n")
    assert "empty line" in one_line_error(run("score", gap, ring_json))


def test_raw_text_prediction_file(tmp_path, ring_json):
    raw = tmp_path / "raw.txt"
    raw.write_text("I think it is " + describe(Skeleton.load(ring_json), "v4") + ".")
    out = json.loads(run("score", raw, ring_json).stdout)
    assert out["mean"]["score"] == 1.0


def test_describe_then_parse_round_trip(tmp_path, ring_json):
    r = run("describe", ring_json, "--version", "v3")
    assert r.exit_code == 0
    desc = tmp_path / "d.txt"
    desc.write_text(r.stdout)
    out = tmp_path / "s.json"
    assert run("parse", desc, "-v", "v3", "-o", out).exit_code == 0
    assert Skeleton.load(out) == Skeleton.load(ring_json)
    junk = tmp_path / "junk.txt"
    junk.write_text("nothing here")
    assert "parse_failed: no JSON object" in one_line_error(run("parse", junk))
    assert "unknown version" in one_line_error(run("describe", ring_json, "-v", "v7"))


def test_console_script_is_installed(ring_json):
    exe = shutil.which("s2ms") or str(Path(__import__("sys").executable).parent / "s2ms")
    done = subprocess.run([exe, "score", str(ring_json), str(ring_json)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["mean"]["score"] == 1.0


def test_every_command_of_the_spec_that_exists_is_registered():
    r = run("--help")
    assert r.exit_code == 0
    for name in ("score", "parse", "describe", "decode", "render", "learning-check"):
        assert name in r.stdout
