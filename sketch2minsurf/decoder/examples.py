"""Hand-made skeletons with known topology: the decoder's test cases, benchmark and demos.

Each function returns a fresh :class:`~sketch2minsurf.skeleton.Skeleton` whose surface topology
is known by construction (genus = cycle rank, one boundary loop per solid leaf), so a decoded
surface can be checked against it; ``grid16`` is the 16-node skeleton of the speed benchmark.
"""

from __future__ import annotations

import itertools

import numpy as np

from sketch2minsurf.skeleton import Skeleton


def _sk(nodes, edges) -> Skeleton:
    pos = [n[:3] for n in nodes]
    sizes = [n[3] for n in nodes]
    pairs = [e[:2] for e in edges]
    types = [e[2] if len(e) > 2 else "solid" for e in edges]
    ops = [e[3] if len(e) > 3 else None for e in edges]
    return Skeleton(pos, sizes, pairs, types, ops)


def pipe() -> Skeleton:
    return _sk([(0, 0, 0, 0.2), (0.3, 0.2, 1.0, 0.15)], [(0, 1)])


def y_shape() -> Skeleton:
    return _sk(
        [(0, 0, 0, 0.2), (1, 0, 0, 0.15), (-0.5, 0.8, 0, 0.15), (-0.5, -0.8, 0.1, 0.15)],
        [(0, 1), (0, 2), (0, 3)],
    )


def square_ring() -> Skeleton:
    return _sk(
        [(0, 0, 0, 0.15), (1, 0, 0, 0.15), (1, 1, 0, 0.12), (0, 1, 0, 0.12)],
        [(0, 1), (1, 2), (2, 3), (3, 0)],
    )


def cube_frame() -> Skeleton:
    corners = list(itertools.product((0.0, 1.0), repeat=3))
    edges = [
        (i, j)
        for i, j in itertools.combinations(range(8), 2)
        if np.abs(np.subtract(corners[i], corners[j])).sum() == 1
    ]
    return _sk([(*c, 0.12) for c in corners], edges)


def k4() -> Skeleton:
    pts = [(1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1)]
    return _sk([(0.6 * x, 0.6 * y, 0.6 * z, 0.15) for x, y, z in pts], list(itertools.combinations(range(4), 2)))


def tree5() -> Skeleton:
    """A tree with five open ends (leaves 3..7)."""
    nodes = [
        (0, 0, 0, 0.16),
        (1, 0.4, 0, 0.14),
        (-1, 0.4, 0, 0.14),
        (0, -1.1, 0, 0.12),
        (1.6, 1.2, 0, 0.1),
        (2.0, -0.1, 0.2, 0.1),
        (-1.6, 1.2, 0, 0.1),
        (-2.0, -0.1, -0.2, 0.1),
    ]
    return _sk(nodes, [(0, 1), (0, 2), (0, 3), (1, 4), (1, 5), (2, 6), (2, 7)])


def mixed() -> Skeleton:
    """A ring of solid and virtual edges with ``link``, ``offlink`` and ``merge`` and two open ends."""
    nodes = [
        (0, 0, 0, 0.15),
        (1, 0, 0, 0.15),
        (1, 1, 0, 0.15),
        (0, 1, 0, 0.15),
        (2, 0, 0, 0.12),
        (2.6, 0.3, 0, 0.12),
        (-0.9, -0.3, 0, 0.12),
    ]
    edges = [
        (0, 1),
        (1, 2, "virtual", "link"),
        (2, 3),
        (3, 0, "virtual", "offlink"),
        (1, 4, "virtual", "merge"),
        (4, 5),
        (0, 6),
    ]
    return _sk(nodes, edges)


def grid16(seed: int = 0) -> Skeleton:
    """A 16-node benchmark skeleton: a jittered 4 x 4 grid with a few open ends."""
    rng = np.random.default_rng(seed)
    nodes = []
    for i in range(4):
        for j in range(4):
            x, y = -0.75 + 0.5 * j + rng.uniform(-0.05, 0.05), 0.75 - 0.5 * i + rng.uniform(-0.05, 0.05)
            nodes.append((x, y, rng.uniform(-0.1, 0.1), rng.uniform(0.06, 0.09)))
    edges = []
    for i in range(4):
        for j in range(4):
            k = 4 * i + j
            if j < 3 and not (i in (0, 3) and j == 1):
                edges.append((k, k + 1))
            if i < 3 and j in (0, 2, 3):
                edges.append((k, k + 4, "solid" if j != 2 else "virtual"))
    return _sk(nodes, edges)


SKELETONS = {
    "pipe": pipe,
    "y": y_shape,
    "square_ring": square_ring,
    "cube_frame": cube_frame,
    "k4": k4,
    "tree5": tree5,
    "mixed": mixed,
}
