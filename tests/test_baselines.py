"""Baselines on hand-made drawings and skeletons, with the answers worked out by hand."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage as ndi
from skimage.draw import line, polygon_perimeter

from sketch2minsurf.baselines import (
    ClassicalConfig,
    best_blind_skeleton,
    classical_skeleton,
    most_common_skeleton,
    structure_key,
)
from sketch2minsurf.frames import camera_to_pixel
from sketch2minsurf.metrics import structural_metrics
from sketch2minsurf.skeleton import Skeleton

SIZE = 750


def blank() -> np.ndarray:
    return np.full((SIZE, SIZE), 255, dtype=np.uint8)


def px(x: float, y: float) -> tuple[int, int]:
    c, r = camera_to_pixel(x, y)
    return int(round(float(r))), int(round(float(c)))


def thick_segments(points, edges, radius_px: int) -> np.ndarray:
    """A shaded-style drawing: tubes of ``radius_px`` around the segments, gray on white."""
    mask = np.zeros((SIZE, SIZE), dtype=bool)
    for a, b in edges:
        rr, cc = line(*px(*points[a]), *px(*points[b]))
        mask[rr, cc] = True
    mask = ndi.distance_transform_edt(~mask) <= radius_px
    img = blank()
    img[mask] = 120
    return img


def outline(mask: np.ndarray) -> np.ndarray:
    """A line drawing of a region: its boundary in black, 2 pixels wide."""
    edge = mask & ~ndi.binary_erosion(mask, iterations=2)
    img = blank()
    img[edge] = 0
    return img


def test_shaded_y_gives_three_ends_and_a_junction():
    pts = [(0.0, 0.0), (0.0, 0.6), (-0.55, -0.35), (0.55, -0.35)]
    img = thick_segments(pts, [(0, 1), (0, 2), (0, 3)], radius_px=18)
    s = classical_skeleton(img)
    assert s is not None
    assert s.n_nodes == 4 and s.n_edges == 3
    assert sorted(s.degree().tolist()) == [1, 1, 1, 3]
    centre = s.positions[int(np.argmax(s.degree()))]
    assert np.hypot(*centre[:2]) < 0.08
    # ends sit within the tube radius of the drawn ends (the skeleton stops short of the cap)
    ends = s.positions[s.degree() == 1][:, :2]
    for x, y in pts[1:]:
        assert np.min(np.hypot(ends[:, 0] - x, ends[:, 1] - y)) < 0.1
    # sizes come from the distance transform: about 18 px in camera units
    assert s.sizes[int(np.argmax(s.degree()))] == pytest.approx(18 * 2 / 749, rel=0.35)
    assert np.all(s.positions[:, 2] == 0)


def test_line_drawing_of_a_ring_is_a_cycle():
    mask = np.zeros((SIZE, SIZE), dtype=bool)
    mask[150:600, 150:600] = True
    mask[190:560, 190:560] = False  # a square annulus 40 px wide around a large void
    s = classical_skeleton(outline(mask))
    assert s is not None
    assert s.cycle_rank() == 1 and s.components() == 1
    assert set(s.degree().tolist()) == {2}


def test_blank_image_gives_no_skeleton():
    assert classical_skeleton(blank()) is None


def test_baseline_scores_well_on_the_drawing_of_a_known_skeleton():
    gt_pts = [(-0.5, 0.0), (0.5, 0.0)]
    gt = Skeleton([[-0.5, 0, 0], [0.5, 0, 0]], [0.05, 0.05], [(0, 1)], ["solid"])
    img = outline(thick_segments(gt_pts, [(0, 1)], radius_px=19) < 255)
    s = classical_skeleton(img)
    m = structural_metrics(s, gt)
    assert m["node_num_acc"] == 1.0 and m["se_connect_acc"] == 1.0
    assert m["score"] > 0.85


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="loop_nodes"):
        ClassicalConfig(loop_nodes=2)


def _path(n: int, shift: float) -> Skeleton:
    pos = [[i + shift, 0.0, 0.0] for i in range(n)]
    return Skeleton(pos, [0.1] * n, [(i, i + 1) for i in range(n - 1)], ["solid"] * (n - 1))


def test_prior_is_the_medoid_of_the_largest_structure_group():
    paths = [_path(3, s) for s in (0.0, 0.1, 0.3)]  # three 3-node paths: the largest group
    others = [_path(5, 0.0), _path(4, 0.0)]
    prior = most_common_skeleton(others + paths)
    assert structure_key(prior) == structure_key(paths[0])
    assert prior == paths[1]  # the middle one is closest to both others


def test_best_blind_answer_beats_every_other_candidate():
    train = [_path(3, 0.0), _path(3, 0.05), _path(4, 0.0)]
    best, mean = best_blind_skeleton(train, candidates=3, against=3)
    for cand in train:
        assert mean >= np.mean([structural_metrics(cand, g)["score"] for g in train]) - 1e-12
    assert best.n_nodes == 3


@pytest.mark.parametrize("mode", ["line", "overlay"])
def test_baseline_reads_a_rendered_ring(mode, ring_json):
    from sketch2minsurf.render import render_skeleton

    gt = Skeleton.load(ring_json)
    image = render_skeleton(gt, modes=[mode])[mode]
    s = classical_skeleton(image)
    m = structural_metrics(s, gt)
    # the ring and the branch are found; the virtual edge is drawn as a solid tube, so VE = 0
    assert m["node_num_acc"] == 1.0 and m["topology_similarity"] > 0.99
    assert m["ve_connect_acc"] == 0.0 and m["score"] > 0.7


@pytest.mark.slow
def test_baseline_reads_some_hand_drawn_rings(ring_json):
    # Hand-drawn strokes (wobble, overshoot, doubled strokes) often add or merge a node for the
    # thinning baseline, so one sketch proves little either way: over ten stroke seeds of the same
    # surface it read the ring exactly for 4 when this was written (3 with a coarser decoder mesh).
    from sketch2minsurf.render import decode_for_render, render_mesh

    gt = Skeleton.load(ring_json)
    mesh = decode_for_render(gt)
    scores = []
    for seed in range(10):
        m = structural_metrics(classical_skeleton(render_mesh(mesh, ["sketch"], seed)["sketch"]), gt)
        scores.append(m["score"] if m["topology_similarity"] > 0.99 else 0.0)
    assert sum(x > 0.7 for x in scores) >= 2, scores
