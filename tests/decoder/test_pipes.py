"""Skeleton checks before the build: each bad input raises DecodeError naming nodes or edges."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sketch2minsurf.decoder import DecodeError, decode
from sketch2minsurf.decoder.pipes import _segment_closest, check_skeleton, make_tubes, open_ends
from sketch2minsurf.skeleton import Skeleton

from sketch2minsurf.decoder.examples import mixed, tree5


def test_missing_sizes_named():
    sk = Skeleton([(0, 0, 0), (1, 0, 0), (2, 0, 0)], [0.1, None, None], [(0, 1), (1, 2)], ["solid"] * 2)
    with pytest.raises(DecodeError, match=r"nodes 1, 2 have no size"):
        decode(sk)


def test_zero_size_named():
    sk = Skeleton([(0, 0, 0), (1, 0, 0)], [0.1, 0.0], [(0, 1)], ["solid"])
    with pytest.raises(DecodeError, match=r"node 1: size is 0"):
        check_skeleton(sk)


def test_coincident_nodes_named():
    sk = Skeleton([(0, 0, 0), (1, 0, 0), (1, 0, 0)], [0.1] * 3, [(0, 1), (0, 2)], ["solid"] * 2)
    with pytest.raises(DecodeError, match=r"nodes 1 and 2 coincide"):
        check_skeleton(sk)


def test_crossing_pipes_named():
    # An X of two edges with no node at the crossing: the tubes would fuse into a loop.
    sk = Skeleton(
        [(-1, 0, 0), (1, 0, 0), (0, -1, 0.05), (0, 1, 0.05)], [0.1] * 4, [(0, 1), (2, 3)], ["solid"] * 2
    )
    with pytest.raises(DecodeError, match=r"edge 0 \(nodes 0-1\) and edge 1 \(nodes 2-3\) cut through"):
        check_skeleton(sk)


def test_acute_neighbours_named():
    # Two edges from node 0 whose far ends nearly touch.
    sk = Skeleton(
        [(0, 0, 0), (1, 0, 0), (1, 0.15, 0)], [0.1] * 3, [(0, 1), (0, 2)], ["virtual"] * 2
    )
    with pytest.raises(DecodeError, match=r"overlap beyond their shared node 0"):
        check_skeleton(sk)


def test_open_end_too_close_to_junction():
    sk = Skeleton(
        [(0, 0, 0), (0.1, 0, 0), (-1, 0, 0), (0, 1, 0)], [0.2] * 4, [(0, 1), (0, 2), (0, 3)], ["solid"] * 3
    )
    with pytest.raises(DecodeError, match=r"edge 0 \(nodes 0-1\): open end at node 1"):
        check_skeleton(sk)


def test_good_skeletons_pass():
    check_skeleton(tree5())
    check_skeleton(mixed())


def test_open_ends_only_on_solid_leaves():
    sk = mixed()
    assert [e.node for e in open_ends(sk)] == [5, 6]
    # A leaf on a virtual edge is capped, not open.
    v = Skeleton([(0, 0, 0), (1, 0, 0)], [0.1, 0.1], [(0, 1)], ["virtual"])
    assert open_ends(v) == []


def test_offlink_shifted_by_smaller_size():
    sk = mixed()
    tubes = make_tubes(sk)
    k = int(np.flatnonzero(tubes.edge == 3)[0])  # 3-0 offlink
    a, b = sk.edges[3]
    shift = tubes.start[k] - sk.positions[a]
    assert np.linalg.norm(shift) == pytest.approx(min(sk.sizes[a], sk.sizes[b]))
    assert abs(shift @ (sk.positions[b] - sk.positions[a])) < 1e-12


pts = st.lists(st.floats(-2, 2, allow_nan=False), min_size=12, max_size=12)


@settings(max_examples=60, deadline=None)
@given(pts)
def test_segment_distance_matches_brute_force(c):
    p1, q1, p2, q2 = (np.array(c[i : i + 3])[None] for i in range(0, 12, 3))
    _, _, d = _segment_closest(p1, q1, p2, q2)
    t = np.linspace(0, 1, 201)
    a = p1 + (q1 - p1) * t[:, None]
    b = p2 + (q2 - p2) * t[:, None]
    brute = np.linalg.norm(a[:, None] - b[None], axis=2).min()
    # Rounding on a near-degenerate segment (length ~1e-9) reaches ~1e-8; the decoder compares
    # distances at the scale of tube radii (~1e-2), so 1e-7 is the accuracy that matters.
    assert d[0] <= brute + 1e-7
    assert d[0] >= brute - 0.02 * (np.linalg.norm(q1 - p1) + np.linalg.norm(q2 - p2)) - 1e-7


def test_open_end_near_other_pipe_named():
    # The open end at node 4 sits right beside the pipe 0-2 (18 degrees apart from node 0):
    # the plane cut there would open a hole in that pipe too.
    sk = Skeleton(
        [(-0.14, -0.82, 0.04), (0.19, 0.57, 0.12), (0.74, -0.35, -0.03), (-0.78, -0.2, -0.01), (0.18, -0.5, 0.08)],
        [0.077, 0.085, 0.07, 0.093, 0.049],
        [(0, 1), (0, 2), (0, 3), (0, 4)],
        ["solid", "solid", "virtual", "solid"],
    )
    with pytest.raises(DecodeError, match=r"edge 3 \(nodes 0-4\): the open end at node 4 is too close to the pipe of edge 1"):
        check_skeleton(sk)


def _random_tree(seed: int) -> Skeleton:
    """A random tree of 4-9 nodes (each joined to its nearest earlier node), mixed edge types."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(4, 10))
    pos = np.c_[rng.uniform(-1, 1, (n, 2)), rng.uniform(-0.15, 0.15, n)]
    edges = [(int(np.argmin(np.linalg.norm(pos[:i] - pos[i], axis=1))), i) for i in range(1, n)]
    types = ["solid" if rng.random() < 0.7 else "virtual" for _ in edges]
    ops = [None if t == "solid" else str(rng.choice(["link", "merge", "offlink"])) for t in types]
    return Skeleton(pos, rng.uniform(0.04, 0.1, n), edges, types, ops)


def test_random_skeletons_decode_or_explain():
    # Random trees with a few extra edges: the build either gives the skeleton's topology or
    # raises a DecodeError, never a wrong surface.
    from sketch2minsurf.decoder import DEFAULT_CONFIG, build_surface
    from sketch2minsurf.decoder.build import expected_topology
    from sketch2minsurf.decoder.checks import topology

    cfg = DEFAULT_CONFIG.replace(remesh=False)
    built = 0
    for seed in range(12):
        sk = _random_tree(seed)
        try:
            m = build_surface(sk, config=cfg)
        except DecodeError as e:
            # Rejected up front by a rule naming nodes or edges, not by the final topology check.
            assert "built surface" not in str(e)
            assert "\n" not in str(e) and ("edge" in str(e) or "node" in str(e))
            continue
        built += 1
        top, want = topology(m), expected_topology(sk)
        assert all(top[k] == v for k, v in want.items())
    assert built >= 3


def test_coarse_default_grid_retries_finer():
    # Seed 0 of the random skeletons above: the default grid (1.6 cells per radius) fuses two
    # tubes into a handle; the build tries once at refine_factor x the cells and gets genus 0.
    # Without the retry (refine_factor 1) the topology check rejects it.
    from sketch2minsurf.decoder import DEFAULT_CONFIG, build_surface
    from sketch2minsurf.decoder.build import expected_topology
    from sketch2minsurf.decoder.checks import topology

    sk = _random_tree(0)
    cfg = DEFAULT_CONFIG.replace(remesh=False)
    with pytest.raises(DecodeError, match="built surface has genus 1"):
        build_surface(sk, config=cfg.replace(refine_factor=1.0))
    m = build_surface(sk, config=cfg)
    top, want = topology(m), expected_topology(sk)
    assert all(top[k] == v for k, v in want.items())
    with pytest.raises(ValueError, match="refine_factor must be at least 1"):
        cfg.replace(refine_factor=0.5)
