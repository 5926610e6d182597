"""The decoded set is swapped in whole: a kill at any rename leaves the old set or the new one.

``s2ms decode`` runs in a child process whose renames (``os.replace``, ``os.rename``, the folder
exchange and the removal of the old folder) are counted; at the k-th one the child dies with
``os._exit`` before doing it, as a ``kill -9`` would. For every k the output folder must hold
exactly the previous result or exactly the new one.
"""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from sketch2minsurf.decoder import write_outputs
from sketch2minsurf.skeleton import Skeleton

ROOT = Path(__file__).resolve().parents[2]

CHILD = r"""
import os, sys
import sketch2minsurf.io as sio

kill_at = int(os.environ["S2MS_TEST_KILL_AT"])
calls = [0]

def counted(fn, mod=None):
    def wrapper(*a, **k):
        calls[0] += 1
        if calls[0] == kill_at:
            os._exit(137)
        return fn(*a, **k)
    return wrapper

os.replace = counted(os.replace)
os.rename = counted(os.rename)
sio.exchange_paths = counted(sio.exchange_paths)
sio._remove = counted(sio._remove)
from sketch2minsurf.cli import app
try:
    app(sys.argv[1:], standalone_mode=False)
finally:
    print("CALLS", calls[0], file=sys.stderr)
"""


def _skeleton(path: Path, size: float) -> Path:
    Skeleton([(0, 0, 0), (0, 0, 0.5)], [size, size], [(0, 1)], ["solid"]).save(path)
    return path


def _decode(sk: Path, out: Path, fmt: str, kill_at: int = 0) -> subprocess.CompletedProcess:
    env = {**os.environ, "S2MS_TEST_KILL_AT": str(kill_at), "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-c", CHILD, "decode", str(sk), "-o", str(out), "--format", fmt,
                           "--resolution", "16"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)


def _snapshot(folder: Path) -> dict[str, object]:
    """Every file of ``folder``: bytes, the report without its timing."""
    snap: dict[str, object] = {}
    for p in sorted(folder.iterdir()):
        if p.name == "report.json":
            rep = json.loads(p.read_text())
            rep.pop("seconds", None), rep.pop("timings", None)
            snap[p.name] = rep
        else:
            snap[p.name] = p.read_bytes()
    return snap


def _temporaries(parent: Path) -> list[str]:
    return sorted(p.name for p in parent.rglob(".*"))


@pytest.mark.slow
def test_kill_at_every_rename_leaves_old_or_new_set(tmp_path):
    old_sk, new_sk = _skeleton(tmp_path / "old.json", 0.5), _skeleton(tmp_path / "new.json", 0.4)
    ref_old, ref_new = tmp_path / "ref_old" / "out", tmp_path / "ref_new" / "out"
    r = _decode(old_sk, ref_old, "stl")
    assert r.returncode == 0, r.stderr
    assert _decode(old_sk, ref_new, "stl").returncode == 0
    r = _decode(new_sk, ref_new, "obj")  # over an old set: the path the kills below take
    assert r.returncode == 0, r.stderr
    n_calls = int(r.stderr.split("CALLS")[-1].split()[0])
    assert n_calls >= 8  # five files written, the rename that finds the folder, the exchange, the clean-up
    old, new = _snapshot(ref_old), _snapshot(ref_new)
    assert old != new and "surface.stl" in old and "surface.stl" not in new  # an earlier --format goes

    outcomes = set()
    for k in range(1, n_calls + 1):
        work = tmp_path / f"k{k}"
        out = work / "out"
        r = _decode(old_sk, out, "stl")
        assert r.returncode == 0, r.stderr
        (out / "notes.txt").write_text("kept\n")  # not a decoder file: it stays with either set
        r = _decode(new_sk, out, "obj", kill_at=k)
        assert r.returncode == 137, (k, r.stderr[-2000:])
        got = _snapshot(out)
        assert got.pop("notes.txt") == b"kept\n", k
        assert got in (old, new), (k, sorted(got))
        outcomes.add("new" if got == new else "old")
        assert not [p for p in out.iterdir() if p.name.startswith(".")], k
        # The next run cleans up what the killed one could not and writes the new set.
        r = _decode(new_sk, out, "obj")
        assert r.returncode == 0, r.stderr
        got = _snapshot(out)
        got.pop("notes.txt")
        assert got == new and _temporaries(work) == [], (k, _temporaries(work))
    assert outcomes == {"old", "new"}  # the kill points fall before and after the swap


def test_bad_preview_path_keeps_previous_set(tmp_path):
    sk = _skeleton(tmp_path / "sk.json", 0.5)
    out = tmp_path / "out"
    assert _decode(sk, out, "stl").returncode == 0
    before = _snapshot(out)
    (tmp_path / "afile").write_text("x")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-m", "sketch2minsurf.cli", "decode", str(_skeleton(tmp_path / "b.json", 0.4)),
                        "-o", str(out), "--preview", str(tmp_path / "afile" / "p.png"), "--resolution", "16"],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2
    err = r.stderr.strip()
    assert err.startswith("error: ") and "\n" not in err and "afile" in err
    after = _snapshot(out)
    after.pop("report.json"), before.pop("report.json")
    assert after == before
    assert _temporaries(tmp_path) == []


def test_disk_full_after_first_file_keeps_previous_set(decoded, tmp_path, monkeypatch):
    from sketch2minsurf.decoder import api

    out = tmp_path / "out"
    write_outputs(decoded("pipe"), out, formats=["stl"])
    before = _snapshot(out)

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(api, "write_3dm", full)
    with pytest.raises(OSError, match="No space left"):
        write_outputs(decoded("mixed"), out, formats=["obj", "3dm"])
    assert _snapshot(out) == before
    assert _temporaries(tmp_path) == []


def test_new_set_drops_files_of_an_earlier_format(decoded, tmp_path):
    out = tmp_path / "out"
    write_outputs(decoded("pipe"), out, formats=["stl", "3dm"])
    (out / "description.txt").write_text("the model's words\n")
    write_outputs(decoded("pipe"), out)
    assert sorted(p.name for p in out.iterdir()) == ["description.txt", "report.json", "solid.ply", "surface.ply"]
    assert _temporaries(tmp_path) == []
