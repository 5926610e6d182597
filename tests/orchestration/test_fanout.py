"""The Dask fan-out on a local cluster: rendering gives what the renders stage gives, decoding
counts every failure with its reason.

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


@pytest.mark.slow
def test_render_fanout_matches_the_stage(tmp_path: Path, prefect_env: dict[str, str]):
    """Same subjects, same params: the Dask fan-out writes the stage's records and images."""
    p = yaml.safe_load((ROOT / "params.yaml").read_text())
    p["subjects"].update(n_train=1, n_val=1, n_test=1)
    p["renders"].update(workers=1)
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump(p, sort_keys=False))
    subjects = tmp_path / "subjects"
    make_subjects(SubjectsParams.from_dict(p["subjects"]), subjects, progress=False)
    make_renders(RendersParams.from_dict(p["renders"]), subjects, tmp_path / "stage", progress=False)

    res, log = _fanout(["render", "--subjects", str(subjects), "--params", str(params),
                        "--out", str(tmp_path / "dask"), "--workers", "2"], prefect_env)
    assert "LocalCluster" in log  # the tasks went to a Dask cluster, not the default thread pool
    stage = {r["id"]: r for r in _records(tmp_path / "stage" / "index.jsonl")}
    dask = {r["id"]: r for r in _records(tmp_path / "dask" / "index.jsonl")}
    assert res == {"rendered": len(stage), "failed": 0} and set(dask) == set(stage) and len(stage) == 3
    for sid, r in stage.items():
        d = dask[sid]
        timing = {"seconds", "cpu_seconds", "wait_seconds"}  # measured per run, the rest is content
        assert {k: v for k, v in d.items() if k not in timing} == {k: v for k, v in r.items() if k not in timing}
        for rel in r["images"].values():
            assert (tmp_path / "dask" / rel).read_bytes() == (tmp_path / "stage" / rel).read_bytes(), rel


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
