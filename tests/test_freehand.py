"""The held-out drawing style ``freehand``: seeded, drawn with the test renders' camera, not a
recolouring of the training styles, never in a training split, and scored apart from the five
test sets."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import binary_dilation, distance_transform_edt

from sketch2minsurf.render import ALL_MODES, FreehandStyle, decode_for_render, png_bytes, render_mesh, sample_camera
from sketch2minsurf.render.freehand import outlines
from sketch2minsurf.subjects import generate_subject

RES = 40  # a coarse decoder grid: the tests check the drawing, not the surface's finish


@pytest.fixture(scope="module")
def meshes():
    out = []
    for i in (0, 5, 9):  # a dendritic subject, a ring, a grid: open ends, holes, occlusions
        s = generate_subject(1, i)
        _, sk = sample_camera(s.skeleton, np.random.default_rng(i))
        out.append(decode_for_render(sk, RES))
    return out


def _lum(rgb: np.ndarray) -> np.ndarray:
    return rgb.astype(np.float64) @ np.array([0.299, 0.587, 0.114])


def _ink(rgb: np.ndarray) -> np.ndarray:
    """Pixels clearly darker than the paper around them (the paper is off-white and grainy)."""
    lum = _lum(rgb)
    return lum < np.median(lum) - 45


def test_same_seed_same_bytes_other_seed_other_drawing(meshes):
    a = render_mesh(meshes[0], ("freehand",), seed=5)["freehand"]
    b = render_mesh(meshes[0], ("freehand",), seed=5)["freehand"]
    c = render_mesh(meshes[0], ("freehand",), seed=6)["freehand"]
    assert a.shape == (750, 750, 3) and a.dtype == np.uint8
    assert png_bytes(a) == png_bytes(b)
    assert not np.array_equal(a, c)
    # Off-white paper, not the renders' pure white.
    lum = _lum(a)
    assert 200 < np.median(lum) < 252 and (lum >= 254.5).mean() < 0.01


def test_adding_freehand_leaves_the_other_images_unchanged(meshes):
    alone = render_mesh(meshes[1], ("line", "sketch", "scan"), seed=3)
    both = render_mesh(meshes[1], ("line", "sketch", "scan", "freehand"), seed=3)
    for m in alone:
        assert np.array_equal(alone[m], both[m]), m


def test_drawn_with_the_test_renders_camera(meshes):
    """The ink sits on the surface's pixels, and the outline of the line render has freehand ink
    next to it: the same camera, so the ground truth's camera-frame skeleton applies unchanged."""
    for mesh in meshes:
        imgs = render_mesh(mesh, ("shaded", "line", "freehand"), seed=1)
        surface = imgs["shaded"] < 255
        ink = _ink(imgs["freehand"])
        assert ink.sum() > 500
        near_surface = binary_dilation(surface, iterations=8)
        assert (ink & ~near_surface).sum() <= 0.01 * ink.sum()
        # Every stretch of the line render's outline has freehand ink within a few pixels.
        line_ink = imgs["line"] < 128
        dist = distance_transform_edt(~ink)
        assert np.median(dist[line_ink]) <= 3.0 and np.mean(dist[line_ink] <= 6) >= 0.85


def _explained(train: np.ndarray, lum: np.ndarray) -> float:
    """Share of the variance of ``lum`` that the best pixel-wise map of ``train`` explains: each
    training gray value mapped to the mean ``lum`` of its pixels (1 for any recolouring)."""
    v, y = train.ravel().astype(int), lum.ravel()
    f = np.bincount(v, y, 256) / np.maximum(np.bincount(v, minlength=256), 1)
    return float(1.0 - np.var(y - f[v]) / np.var(y))


def test_not_a_recolouring_of_the_training_styles(meshes):
    """No pixel-wise map (a recolouring, a tone curve, paper and grain added) of a training style
    gives the freehand image: the best such map of line, shaded or overlay explains well under
    half of its variance, where a recoloured line render is explained almost whole. Part of its
    ink (the hand's shading) lies far from every line of the line render."""
    for k, mesh in enumerate(meshes):
        imgs = render_mesh(mesh, ("line", "shaded", "overlay", "sketch", "freehand"), seed=2)
        lum = _lum(imgs["freehand"])
        for mode in ("line", "shaded", "overlay", "sketch"):
            assert _explained(imgs[mode], lum) < 0.6, mode
        recoloured = 20 + 0.9 * imgs["line"] + np.random.default_rng(k).normal(0, 3, lum.shape)
        assert _explained(imgs["line"], recoloured) > 0.95  # the measure sees a recolouring
        ink = _ink(imgs["freehand"])
        far_from_lines = distance_transform_edt(imgs["line"] >= 128) > 4
        assert (ink & far_from_lines).sum() >= 0.05 * ink.sum()


def test_outlines_follow_depth_steps_and_the_silhouette():
    """Two overlapping discs at different depths: the near disc's whole rim and the uncovered part
    of the far disc's rim are outlines; the far rim hidden behind the near disc is not."""
    n = 200
    yy, xx = np.mgrid[0:n, 0:n].astype(float)
    near = (xx - 80) ** 2 + (yy - 100) ** 2 < 40 ** 2
    far = (xx - 120) ** 2 + (yy - 100) ** 2 < 40 ** 2
    depth = np.full((n, n), -np.inf)
    depth[far] = 0.0
    depth[near] = 0.5
    mask = near | far
    polys = outlines(depth, mask, FreehandStyle())
    pts = np.concatenate(polys)
    r_near = np.hypot(pts[:, 0] - 80, pts[:, 1] - 100)
    r_far = np.hypot(pts[:, 0] - 120, pts[:, 1] - 100)
    on_near, on_far = np.abs(r_near - 40) < 2.5, np.abs(r_far - 40) < 2.5
    assert (on_near | on_far).all()
    # The far rim inside the near disc is hidden: no outline there.
    assert not (on_far & (r_near < 36)).any()
    # The near disc's rim inside the far disc (the depth step) is drawn.
    assert (on_near & (r_far < 36)).sum() >= 3


def test_bad_settings_and_modes_are_one_line_errors():
    from tasks.dataset import VersionParams
    from tasks.renders import RendersParams

    assert ALL_MODES[-1] == "freehand"
    with pytest.raises(ValueError, match="held-out style, for the test split only"):
        RendersParams.from_dict({"modes": {"train": ["line", "freehand"]}})
    with pytest.raises(ValueError, match="held-out style"):
        RendersParams.from_dict({"modes": {"val": ["freehand"]}})
    assert "freehand" in RendersParams.from_dict({"modes": {"test": ["line", "freehand"]}}).modes["test"]
    with pytest.raises(ValueError, match="held-out drawing style, never trained on"):
        VersionParams.from_dict("v4", {"prompt": "TextDetailed", "images": ["freehand"]})
    with pytest.raises(ValueError, match="unknown freehand setting"):
        RendersParams.from_dict({"freehand": {"crayon": 1}})
    with pytest.raises(ValueError, match="low must be <= high"):
        FreehandStyle(width=(3.0, 1.0))


def test_held_out_sets_are_scored_but_stay_out_of_the_overall():
    from sketch2minsurf.evaluation.evaluate import summarise
    from sketch2minsurf.evaluation.params import EvaluateParams
    from sketch2minsurf.metrics import METRIC_KEYS

    def lines(test_set, score, n=3):
        return [{"test_set": test_set, "id": f"t{i}", "status": "ok",
                 "metrics": {m: (score if m == "score" else 0.5) for m in METRIC_KEYS}} for i in range(n)]

    got = summarise(lines("line", 0.8) + lines("scan", 0.4) + lines("freehand", 0.1), ("line", "scan"), 1,
                    held_out=("freehand",))
    assert got["overall"]["score"] == pytest.approx(0.6)
    assert got["test_sets"]["freehand"]["score"] == pytest.approx(0.1) and got["test_sets"]["freehand"]["count"] == 3
    with pytest.raises(ValueError, match="held out or not"):
        EvaluateParams.from_dict({"test_sets": ["line", "freehand"], "held_out": ["freehand"]})
    assert EvaluateParams.from_dict({}).held_out == ("freehand",)
    assert EvaluateParams.from_dict({"held_out": []}).held_out == ()


def test_report_puts_held_out_columns_after_overall():
    from sketch2minsurf.report.render import markdown_table
    from sketch2minsurf.report.store import EvalRow
    from sketch2minsurf.report.table import ablation_table, test_set_table

    metrics = {"score": 0.5, "score_std": 0.1, "score.line": 0.6, "score.scan": 0.4,
               "score.freehand": 0.2, "node_num_acc.freehand": 0.3}
    row = EvalRow("v4_2", "v4.2", "Best model", "model", ("ablation",), "000", "fast_vlm", "single", "r1",
                  "FINISHED", 0, {"steps": "3"}, metrics)
    base = ablation_table([row])
    t = test_set_table(base, [row], ["line", "scan"], ["freehand"])
    headers = [c.header for c in t.columns]
    assert headers[1:5] == ["line", "scan", "Overall", "±std"]
    assert headers[5:] == ["freehand score (held out)", "freehand NodeNum Acc (held out)"]
    assert t.rows[0][5:] == [0.2, 0.3]
    assert "not part of Overall" in markdown_table(t)
