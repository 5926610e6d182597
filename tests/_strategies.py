"""Hypothesis strategies shared by the tests: random valid skeletons.

Positions come from a seeded numpy generator so they are continuous: the Hungarian matching then
has a unique optimum, which the permutation test relies on.
"""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from sketch2minsurf.skeleton import Skeleton


@st.composite
def skeletons(draw, min_nodes: int = 1, max_nodes: int = 16, sizes: bool = True, scale: float = 1.0):
    n = draw(st.integers(min_nodes, max_nodes))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-scale, scale, size=(n, 3))
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    chosen = draw(st.lists(st.sampled_from(pairs), unique=True, max_size=min(len(pairs), 3 * n))) if pairs else []
    types = [draw(st.sampled_from(["solid", "virtual"])) for _ in chosen]
    ops = [draw(st.sampled_from(["link", "merge", "offlink"])) if t == "virtual" else None for t in types]
    sz = rng.uniform(0.01, 0.3, size=n) if sizes else None
    return Skeleton(pos, sz, chosen, types, ops)
