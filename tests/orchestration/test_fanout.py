"""The Dask fan-out on a local cluster: rendering gives what the renders stage gives (records,
summary, images, and the failure threshold), decoding counts every failure with its reason.

Both flows run as their command line runs them (``python -m flows.fanout``), against the
session's Prefect server, with two Dask worker processes.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from tasks.renders import RendersParams, make_renders
from tasks.subjects import SubjectsParams, make_subjects

from .conftest import ROOT


def _fanout(args: list[str], env: dict[str, str]) -> tuple[dict, str]:
    res = subprocess.run([sys.executable, "-m", "flows.fanout", *args], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=300)
    out = res.stdout + res.stderr
    assert res.returncode == 0, out[-4000:]
    return json.loads(res.stdout.strip().splitlines()[-1]), out


def _records(path: Path) -> list[dict]:
    return [json.loads(x) for x in path.read_text().splitlines() if x.strip()]


# Measured per run (or by how many processes ran): everything else is content and must agree.
TIMING = {"seconds", "cpu_seconds", "wait_seconds"}
SUMMARY_TIMING = {"wall_seconds", "workers", "median_seconds_per_subject", "cpu_seconds", "utilisation",
                  "wait_seconds", "contention", "idle"}


def _content(records: list[dict]) -> dict[str, dict]:
    return {r["id"]: {k: v for k, v in r.items() if k not in TIMING} for r in records}


def _summary(folder: Path) -> dict:
    return {k: v for k, v in json.loads((folder / "summary.json").read_text()).items() if k not in SUMMARY_TIMING}


def _tiny(tmp_path: Path, **renders) -> tuple[dict, Path, Path]:
    p = yaml.safe_load((ROOT / "params.yaml").read_text())
    p["subjects"].update(n_train=1, n_val=1, n_test=1)
    p["renders"].update(workers=1, **renders)
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump(p, sort_keys=False))
    subjects = tmp_path / "subjects"
    make_subjects(SubjectsParams.from_dict(p["subjects"]), subjects, progress=False)
    return p, params, subjects


@pytest.mark.slow
def test_render_fanout_matches_the_stage(tmp_path: Path, prefect_env: dict[str, str]):
    """Same subjects, same params: the Dask fan-out writes the stage's records, summary and images."""
    p, params, subjects = _tiny(tmp_path)
    make_renders(RendersParams.from_dict(p["renders"]), subjects, tmp_path / "stage", progress=False)

    res, log = _fanout(["render", "--subjects", str(subjects), "--params", str(params),
                        "--out", str(tmp_path / "dask"), "--workers", "2", "--chunk", "2"], prefect_env)
    assert "LocalCluster" in log  # the tasks went to a Dask cluster, not the default thread pool
    stage = _content(_records(tmp_path / "stage" / "index.jsonl"))
    dask = _content(_records(tmp_path / "dask" / "index.jsonl"))
    assert res == {"rendered": len(stage), "failed": 0} and len(stage) == 3
    assert dask == stage
    assert list(dask) == list(stage)  # the same order: the index is the subjects' order
    assert _summary(tmp_path / "dask") == _summary(tmp_path / "stage")
    assert json.loads((tmp_path / "dask" / "summary.json").read_text())["workers"] == 2
    assert (tmp_path / "dask" / "failures.jsonl").read_text() == (tmp_path / "stage" / "failures.jsonl").read_text() == ""
    for r in stage.values():
        for rel in r["images"].values():
            assert (tmp_path / "dask" / rel).read_bytes() == (tmp_path / "stage" / rel).read_bytes(), rel


@pytest.mark.slow
def test_render_fanout_fails_past_the_stages_threshold(tmp_path: Path, prefect_env: dict[str, str]):
    """A subject that cannot render counts against max_failed_fraction in the fan-out as in the stage."""
    p, params, subjects = _tiny(tmp_path, max_failed_fraction=0.0,
                                modes={"train": [], "val": [], "test": ["line"]})
    lines = (subjects / "test.jsonl").read_text().splitlines()
    bad = json.loads(lines[0])
    bad["skeleton"]["nodes"][0]["size"] = 0.0
    (subjects / "test.jsonl").write_text("\n".join([json.dumps(bad)] + lines[1:]) + "\n")

    with pytest.raises(RuntimeError, match="1 of 1 test subjects failed") as stage_error:
        make_renders(RendersParams.from_dict(p["renders"]), subjects, tmp_path / "stage", progress=False)
    res = subprocess.run([sys.executable, "-m", "flows.fanout", "render", "--subjects", str(subjects), "--params",
                          str(params), "--out", str(tmp_path / "dask"), "--workers", "2"],
                         cwd=ROOT, env=prefect_env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 2, res.stdout[-2000:] + res.stderr[-4000:]
    last = res.stderr.strip().splitlines()[-1]
    want = str(stage_error.value).replace(str(tmp_path / "stage"), str(tmp_path / "dask"))
    assert last == "error: " + " ".join(want.split())  # the stage's own message, one line
    for name in ("index.jsonl", "failures.jsonl"):
        assert _content(_records(tmp_path / "dask" / name)) == _content(_records(tmp_path / "stage" / name)), name
    assert [f["seed"] for f in _records(tmp_path / "dask" / "failures.jsonl")] == [bad["seed"]]
    assert _summary(tmp_path / "dask") == _summary(tmp_path / "stage")
    assert _summary(tmp_path / "dask")["splits"]["test"] == {"subjects": 1, "rendered": 0, "failed": 1}


@pytest.mark.slow
def test_decode_fanout_counts_failures(tmp_path: Path, prefect_env: dict[str, str]):
    """A good skeleton decodes; a null and an invalid prediction are failures with reasons."""
    good = {"nodes": [{"x": 0, "y": 0, "z": 0, "size": 0.3}, {"x": 0, "y": 0.3, "z": 0, "size": 0.3}],
            "edges": [{"source": 0, "target": 1, "type": "solid"}]}
    loop = {"nodes": [{"x": 0, "y": 0, "z": 0, "size": 0.3}], "edges": [{"source": 0, "target": 0, "type": "solid"}]}
    src = tmp_path / "preds.jsonl"
    src.write_text("\n".join(json.dumps(x) for x in (good, None, {"skeleton": loop, "status": "ok"})) + "\n")
    out = tmp_path / "surfaces"
    res, _ = _fanout(["decode", "--skeletons", str(src), "--out", str(out), "--resolution", "24",
                      "--workers", "2"], prefect_env)
    assert res == {"decoded": 1, "failed": 2, "edge_manifold": 1, "watertight": 1}
    rows = {r["index"]: r for r in _records(out / "decoded.jsonl")}
    assert rows[0]["genus"] == 0 and (out / "00000" / "surface.ply").is_file() and (out / "00000" / "report.json").is_file()
    assert "did not parse" in rows[1]["error"] and "self" in rows[2]["error"].lower()
    assert not (out / "00001").exists() and not (out / "00002").exists()
