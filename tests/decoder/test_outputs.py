"""Files: formats written atomically and readable back; the CLI's exit codes and messages."""

from __future__ import annotations

import json

import pytest
import trimesh
from typer.testing import CliRunner

from sketch2minsurf.decoder import DecodeError, write_outputs
from sketch2minsurf.skeleton import Skeleton





def test_write_all_formats(decoded, tmp_path):
    res = decoded("mixed")
    written = write_outputs(res, tmp_path / "out", formats=["obj,glb", "stl", "3dm"], preview=tmp_path / "p.png")
    names = sorted(p.name for p in written)
    for stem in ("surface", "solid"):
        for ext in ("ply", "obj", "glb", "stl"):
            assert f"{stem}.{ext}" in names
    assert "surface.3dm" in names and "report.json" in names and "p.png" in names
    # No temporary files are left behind.
    assert not [p for p in (tmp_path / "out").iterdir() if p.name.startswith(".")]
    surf = trimesh.load(tmp_path / "out" / "surface.ply", process=False)
    assert len(surf.faces) == len(res.surface.faces)
    solid = trimesh.load(tmp_path / "out" / "solid.stl")
    assert solid.is_watertight
    glb = trimesh.load(tmp_path / "out" / "surface.glb", force="mesh")
    assert len(glb.faces) == len(res.surface.faces)
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["genus"] == 1 and report["boundary_loops"] == 2


def test_3dm_has_layers_curves_and_sizes(decoded, tmp_path):
    import rhino3dm

    res = decoded("mixed")
    write_outputs(res, tmp_path, formats=["3dm"])
    model = rhino3dm.File3dm.Read(str(tmp_path / "surface.3dm"))
    layers = {model.Layers[i].Name: i for i in range(len(model.Layers))}
    assert {"surface", "solid", "skeleton solid edges", "skeleton virtual edges", "skeleton nodes"} <= set(layers)
    by_layer: dict[str, list] = {name: [] for name in layers}
    inv = {i: n for n, i in layers.items()}
    for obj in model.Objects:
        by_layer[inv[obj.Attributes.LayerIndex]].append(obj)
    sk = res.skeleton
    assert len(by_layer["skeleton solid edges"]) == int((sk.edge_types == 1).sum())
    assert len(by_layer["skeleton virtual edges"]) == int((sk.edge_types == 2).sum())
    ops = sorted(o.Attributes.GetUserString("operator") for o in by_layer["skeleton virtual edges"])
    assert ops == ["link", "merge", "offlink"]
    sizes = sorted(
        (int(o.Attributes.GetUserString("node")), float(o.Attributes.GetUserString("size")))
        for o in by_layer["skeleton nodes"]
    )
    assert [s for _, s in sizes] == pytest.approx(list(sk.sizes))
    mesh = by_layer["surface"][0].Geometry
    assert len(mesh.Faces) == len(res.surface.faces)
    assert Skeleton.from_dict(json.loads(model.Strings["sketch2minsurf.skeleton"])) == sk


def test_unknown_format_rejected(decoded, tmp_path):
    with pytest.raises(DecodeError, match="unknown format 'dxf'"):
        write_outputs(decoded("pipe"), tmp_path, formats=["dxf"])


def test_cli_decode_writes_outputs(app, tmp_path):
    path = tmp_path / "sk.json"
    Skeleton([(0, 0, 0), (0, 0, 0.5)], [0.5, 0.5], [(0, 1)], ["solid"]).save(path)
    out = tmp_path / "out"
    r = CliRunner().invoke(app, ["decode", str(path), "-o", str(out), "--format", "stl", "--preview", str(out / "p.png")])
    assert r.exit_code == 0, r.output
    assert {"surface.ply", "solid.ply", "report.json", "surface.stl", "solid.stl", "p.png"} <= {
        p.name for p in out.iterdir()
    }
    rep = json.loads((out / "report.json").read_text())
    assert rep["relaxation"]["stopped"] == "converged"


@pytest.mark.parametrize(
    "skeleton, message",
    [
        ({"nodes": [{"x": 0, "y": 0, "z": 0, "size": 0.1}, {"x": 1, "y": 0, "z": 0}],
          "edges": [{"source": 0, "target": 1, "type": "solid"}]}, "node 1 has no size"),
        ({"nodes": [{"x": 0, "y": 0, "z": 0, "size": 0.1}, {"x": 1, "y": 0, "z": 0, "size": 0}],
          "edges": [{"source": 0, "target": 1, "type": "solid"}]}, "node 1: size is 0"),
        ({"nodes": [{"x": 0, "y": 0, "z": 0, "size": 0.1}],
          "edges": [{"source": 0, "target": 3, "type": "solid"}]}, "edge 0: target 3 is out of range"),
        ("not json", "not valid JSON"),
    ],
)
def test_cli_bad_input_exit_2_one_line(app, tmp_path, skeleton, message):
    path = tmp_path / "bad.json"
    path.write_text(skeleton if isinstance(skeleton, str) else json.dumps(skeleton))
    out = tmp_path / "out"
    r = CliRunner().invoke(app, ["decode", str(path), "-o", str(out)])
    assert r.exit_code == 2
    err = r.stderr.strip()
    assert err.startswith("error: ") and message in err and "\n" not in err
    assert not out.exists()  # nothing written


def test_cli_bad_alpha(app, tmp_path):
    path = tmp_path / "sk.json"
    Skeleton([(0, 0, 0), (0, 0, 0.5)], [0.5, 0.5], [(0, 1)], ["solid"]).save(path)
    r = CliRunner().invoke(app, ["decode", str(path), "-o", str(tmp_path / "o"), "--alpha", "1.5"])
    assert r.exit_code == 2 and "alpha must be in [0, 1)" in r.stderr


def test_skeleton_import_stays_light():
    import subprocess
    import sys

    code = "import sys, sketch2minsurf.skeleton; print('trimesh' in sys.modules, 'torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False"]


def test_cli_bad_format_fails_fast(app, tmp_path):
    path = tmp_path / "sk.json"
    Skeleton([(0, 0, 0), (0, 0, 0.5)], [0.5, 0.5], [(0, 1)], ["solid"]).save(path)
    r = CliRunner().invoke(app, ["decode", str(path), "-o", str(tmp_path / "o"), "--format", "obj,dxf"])
    assert r.exit_code == 2 and "unknown format 'dxf'" in r.stderr
    assert not (tmp_path / "o").exists()


def test_files_get_ordinary_permissions(decoded, tmp_path):
    import os
    import stat

    write_outputs(decoded("pipe"), tmp_path, formats=["stl"])
    umask = os.umask(0)
    os.umask(umask)
    for name in ("surface.ply", "solid.ply", "report.json", "surface.stl"):
        mode = stat.S_IMODE((tmp_path / name).stat().st_mode)
        assert mode == 0o666 & ~umask, (name, oct(mode))
