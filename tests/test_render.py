"""Renderer: the camera frame maps to pixels exactly, surfaces cover their nodes, empty space
stays empty, and one seed gives the same bytes."""

from __future__ import annotations

import glob

import numpy as np
import pytest
import trimesh
from typer.testing import CliRunner

from sketch2minsurf.frames import camera_to_pixel
from sketch2minsurf.render import (
    MODES,
    Camera,
    CameraRanges,
    RenderStyle,
    decode_for_render,
    fit_to_view,
    png_bytes,
    render_mesh,
    sample_camera,
    view_rotation,
)
from sketch2minsurf.render.camera import surface_extent_points
from sketch2minsurf.skeleton import SOLID, Skeleton
from sketch2minsurf.subjects import generate_subject

RES = 40  # a coarse decoder grid: the tests check geometry, not finish


@pytest.fixture(scope="module")
def subjects():
    """A few camera-frame subjects of different families with their decoded surfaces."""
    out = []
    for i in (0, 1, 2, 5, 9):
        s = generate_subject(1, i)
        cam, sk = sample_camera(s.skeleton, np.random.default_rng(i))
        out.append((s.family, sk, decode_for_render(sk, RES)))
    return out


def test_view_rotation_is_a_rotation():
    for cam in (Camera(0, 0, 0), Camera(37, 51, 5), Camera(200, -20, -8), Camera(10, 90, 0)):
        R = view_rotation(cam)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.isclose(np.linalg.det(R), 1.0)


def test_fit_to_view_fills_the_requested_extent():
    sk = generate_subject(0, 3).skeleton
    cam_sk = fit_to_view(sk, Camera(30, 40, 3), fill=0.8)
    pts, rad = surface_extent_points(cam_sk)
    lo = (pts[:, :2] - rad[:, None]).min(axis=0)
    hi = (pts[:, :2] + rad[:, None]).max(axis=0)
    assert np.isclose(max(hi - lo) / 2, 0.8)
    assert np.allclose((lo + hi) / 2, 0.0, atol=1e-12)
    # Uniform scale: lengths and sizes shrink by the same factor.
    s = cam_sk.sizes / sk.sizes
    e = np.linalg.norm(np.diff(cam_sk.positions[cam_sk.edges], axis=1), axis=-1)[:, 0]
    e0 = np.linalg.norm(np.diff(sk.positions[sk.edges], axis=1), axis=-1)[:, 0]
    assert np.allclose(s, s[0]) and np.allclose(e / e0, s[0])


def test_sample_camera_stays_in_ranges():
    ranges = CameraRanges(elevation=(20.0, 30.0), roll=(-2.0, 2.0))
    sk = generate_subject(0, 4).skeleton
    cam, _ = sample_camera(sk, np.random.default_rng(0), ranges)
    assert 20 <= cam.elevation <= 30 and -2 <= cam.roll <= 2 and 0 <= cam.azimuth <= 360


def test_pixel_mapping_is_exact():
    """A small sphere at (x, y) is centred on pixel ((x + 1) / 2 * 749, (1 - y) / 2 * 749)."""
    for x, y in ((0.0, 0.0), (0.5, -0.3), (-0.9, 0.9)):
        m = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
        m.apply_translation([x, y, 0.1])
        img = render_mesh(m, ("shaded",))["shaded"]
        rows, cols = np.nonzero(img < 255)
        col, row = camera_to_pixel(x, y)
        assert abs((cols.min() + cols.max()) / 2 - col) <= 0.5
        assert abs((rows.min() + rows.max()) / 2 - row) <= 0.5
        r_px = 0.05 * 749 / 2
        assert abs((cols.max() - cols.min()) / 2 - r_px) <= 1.0


def test_every_mode_is_750_square_gray(subjects):
    _, _, mesh = subjects[0]
    imgs = render_mesh(mesh, MODES, seed=3)
    assert list(imgs) == list(MODES)
    for m, img in imgs.items():
        assert img.shape == (750, 750) and img.dtype == np.uint8, m
        assert img.min() < 100, f"{m} has no dark strokes or shading"


def _segment_distance(px: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip(((px - a) @ ab) / max(ab @ ab, 1e-12), 0, 1)
    return np.linalg.norm(px - (a + t[:, None] * ab), axis=1)


def nodes_on_surface(sk: Skeleton, shaded: np.ndarray) -> np.ndarray:
    """(n,) bool: each node's pixel shows the surface.

    A junction node lies inside its pipes, so its own pixel must be surface. An open end lies at
    the centre of its boundary circle; looking straight down the pipe one sees through it, so
    there the test asks for surface within the circle's radius instead.
    """
    col, row = camera_to_pixel(sk.positions[:, 0], sk.positions[:, 1])
    c, r = np.rint(col).astype(int), np.rint(row).astype(int)
    on = shaded[r, c] < 255
    deg, solid_deg = sk.degree(), sk.degree(SOLID)
    for i in np.flatnonzero((deg == 1) & (solid_deg == 1) & ~on):
        rad = int(np.ceil(sk.sizes[i] * 749 / 2))
        win = shaded[max(0, r[i] - rad): r[i] + rad + 1, max(0, c[i] - rad): c[i] + rad + 1]
        on[i] = bool((win < 255).any())
    return on


def test_nodes_on_surface_and_empty_space_empty(subjects):
    style = RenderStyle()
    for family, sk, mesh in subjects:
        img = render_mesh(mesh, ("shaded", "line"))
        shaded = img["shaded"]
        assert shaded[shaded < 255].max() <= style.shade_range[1]
        assert nodes_on_surface(sk, shaded).all(), f"{family}: a node's pixel is off the surface"
        col, row = camera_to_pixel(sk.positions[:, 0], sk.positions[:, 1])
        # Far from every pipe (and its open-end prolongation) nothing is drawn.
        h = shaded.shape[0]
        yy, xx = np.mgrid[0:h:3, 0:h:3]
        px = np.stack([xx.ravel(), yy.ravel()], axis=1).astype(float)
        nodes = np.stack([col, row], axis=1)
        segs = [(nodes[a], nodes[b]) for a, b in sk.edges.tolist()]
        deg = sk.degree()
        for (a, b), t in zip(sk.edges.tolist(), sk.edge_types.tolist()):
            for n, m in ((a, b), (b, a)):
                if t == SOLID and deg[n] == 1:
                    u = (nodes[n] - nodes[m]) / np.linalg.norm(nodes[n] - nodes[m])
                    segs.append((nodes[n], nodes[n] + u * 1.5 * sk.sizes[n] * 749 / 2))
        d = np.min([_segment_distance(px, a, b) for a, b in segs], axis=0)
        far = d > 2.5 * sk.sizes.max() * 749 / 2 + 4
        sample = shaded[yy.ravel(), xx.ravel()]
        assert (sample[far] == 255).all(), f"{family}: surface drawn far from the skeleton"
        lines = img["line"][yy.ravel(), xx.ravel()]
        assert (lines[far] == 255).all(), f"{family}: a line drawn far from the skeleton"


def test_same_seed_same_bytes(subjects):
    _, _, mesh = subjects[1]
    a = render_mesh(mesh, MODES, seed=5)
    b = render_mesh(mesh, MODES, seed=5)
    for m in MODES:
        assert png_bytes(a[m]) == png_bytes(b[m]), m
    c = render_mesh(mesh, ("sketch",), seed=6)
    assert not np.array_equal(a["sketch"], c["sketch"])


def test_line_strokes_sit_on_the_surface_outline(subjects):
    """Line pixels lie on or next to the surface (silhouettes hug its edge)."""
    from scipy.ndimage import binary_dilation

    _, _, mesh = subjects[2]
    img = render_mesh(mesh, ("shaded", "line"))
    surface = binary_dilation(img["shaded"] < 255, iterations=3)
    ink = img["line"] < 128
    assert ink.sum() > 200
    assert (ink & ~surface).sum() == 0


def test_unknown_mode_and_style_are_rejected():
    m = trimesh.creation.icosphere(radius=0.2)
    with pytest.raises(ValueError, match="allowed: line, shaded"):
        render_mesh(m, ("pastel",))
    with pytest.raises(ValueError, match="unknown style setting"):
        RenderStyle.from_dict({"colour": 1})


def test_render_command(tmp_path):
    import typer

    from sketch2minsurf.render.cli import render_command

    app = typer.Typer()
    app.command("render")(render_command)
    app.command("noop")(lambda: None)  # two commands, so typer keeps the sub-command name
    sk = Skeleton([[-0.5, 0.0, 0.0], [0.5, 0.2, 0.0]], [0.1, 0.1], [(0, 1)], ["solid"])
    src = tmp_path / "sk.json"
    sk.save(src)
    out = tmp_path / "o.png"
    runner = CliRunner()
    res = runner.invoke(app, ["render", str(src), "-o", str(out), "--mode", "shaded", "--resolution", "32"])
    assert res.exit_code == 0, res.output
    from PIL import Image

    img = np.asarray(Image.open(out))
    assert img.shape == (750, 750)
    col, row = camera_to_pixel(0.0, 0.1)  # the middle of the pipe
    assert img[int(round(float(row))), int(round(float(col)))] < 255
    bad = runner.invoke(app, ["render", str(src), "-o", str(out), "--mode", "pastel"])
    assert bad.exit_code == 2 and "error: unknown mode" in bad.output
    missing = runner.invoke(app, ["render", str(tmp_path / "nope.json"), "-o", str(out)])
    assert missing.exit_code == 2 and "no such file" in missing.output


def test_png_bytes_keep_every_pixel():
    # The encoder's settings (zlib level 1, run-length strategy) are lossless on line art and
    # on noise alike.
    from io import BytesIO

    from PIL import Image

    rng = np.random.default_rng(0)
    noise = rng.integers(0, 256, (750, 750), dtype=np.uint8)
    art = np.full((750, 750), 255, np.uint8)
    art[100:110, 50:700] = 0
    for img in (noise, art):
        back = np.asarray(Image.open(BytesIO(png_bytes(img))))
        assert back.dtype == np.uint8 and np.array_equal(back, img)


def test_render_subject_reports_its_cpu_and_the_pool_split(tmp_path):
    from tasks.renders import RendersParams, _pool_use, render_subject

    s = generate_subject(1, 0)
    subj = {"id": "s0", "split": "test", "index": 0, "seed": 1, "family": s.family, "hash": "h",
            "n_nodes": s.skeleton.n_nodes, "skeleton": s.skeleton.to_dict()}
    p = RendersParams.from_dict({"decode_resolution": [24, 40]}).to_dict()
    rec = render_subject({"subject": subj, "params": p, "modes": ["shaded"], "out": str(tmp_path)})
    assert "error" not in rec, rec.get("error")
    assert 0 < rec["cpu_seconds"] and rec["seconds"] > 0
    if glob.glob("/proc/self/task/*/schedstat"):  # Linux: the run-queue wait is measured
        assert isinstance(rec["wait_seconds"], float) and rec["wait_seconds"] >= 0
    else:
        assert rec["wait_seconds"] is None
    assert (tmp_path / rec["images"]["shaded"]).exists()
    # Two workers for 10 s: 12 CPU-s computing, 6 s waiting for a core, so 2 s of 20 idle.
    use = _pool_use([{"cpu_seconds": 7.0, "wait_seconds": 2.0}, {"cpu_seconds": 5.0, "wait_seconds": 4.0}], 10.0, 2)
    assert use == {"cpu_seconds": 12.0, "utilisation": 0.6, "wait_seconds": 6.0, "contention": 0.3, "idle": 0.1}
    # Without run-queue figures (not Linux) only the CPU share is reported.
    assert _pool_use([{"cpu_seconds": 4.0, "wait_seconds": None}], 10.0, 2) == {"cpu_seconds": 4.0, "utilisation": 0.2}
