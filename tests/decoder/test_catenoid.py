"""Known answers of the relaxation: the catenoid between two rings, and the pinch beyond it.

Two open ends of radius R at distance h span a catenoid when h < 1.3255 R; its area is
pi c (h + c sinh(h / c)) with c cosh(h / 2c) = R (the larger root, the stable catenoid).
"""

from __future__ import annotations

import math

import pytest
from scipy.optimize import brentq

from sketch2minsurf.decoder import decode
from sketch2minsurf.decoder.build import build_surface
from sketch2minsurf.decoder.relax import relax
from sketch2minsurf.skeleton import Skeleton


def catenoid(h: float, R: float) -> tuple[float, float]:
    """(area, neck radius c) of the stable catenoid spanning two coaxial rings."""
    g = lambda c: c * math.cosh(h / (2 * c)) - R  # noqa: E731
    # g has its minimum where x = h / 2c solves coth x = x (x* = 1.19968); g(R) > 0, so the
    # larger root lies between that minimum and R.
    x_star = brentq(lambda x: math.cosh(x) - x * math.sinh(x), 1.0, 1.5)
    lo = h / (2 * x_star)
    c = brentq(g, lo, R)
    return math.pi * c * (h + c * math.sinh(h / c)), c


def rings(h: float, R: float = 1.0) -> Skeleton:
    return Skeleton([(0, 0, 0), (0, 0, h)], [R, R], [(0, 1)], ["solid"])


def test_closed_form_is_sane():
    # For h -> 0 the catenoid tends to the cylinder, area -> 2 pi R h.
    a, c = catenoid(0.01, 1.0)
    assert a == pytest.approx(2 * math.pi * 0.01, rel=1e-3)
    assert c == pytest.approx(1.0, abs=1e-3)


@pytest.mark.parametrize("h", [1.0, 0.5])
def test_catenoid_area(h):
    area, c = catenoid(h, 1.0)
    sk = rings(h)
    rel = relax(build_surface(sk, resolution=60), sk, alpha=0.6)
    assert rel.stopped == "converged"
    assert rel.constrained_fraction == 0.0  # the neck c > 0.6: a free minimal surface
    assert abs(rel.mesh.area - area) / area < 0.005
    assert rel.neck_ratio == pytest.approx(c, rel=0.01)


def test_catenoid_through_decode_scales():
    # The same answer at another scale and position: nothing depends on absolute units.
    h, R = 0.25, 0.25  # h / R = 1
    area, _ = catenoid(h, R)
    sk = Skeleton([(3, -1, 2), (3, -1 + h, 2)], [R, R], [(0, 1)], ["solid"])
    res = decode(sk, resolution=60)
    assert abs(res.report["area"] - area) / area < 0.005
    assert res.report["relaxation"]["stopped"] == "converged"


def test_free_flow_beyond_critical_pinches():
    sk = rings(1.5)
    rel = relax(build_surface(sk, resolution=60), sk, alpha=0.0)
    assert rel.stopped == "pinch"
    assert rel.neck_ratio > 0.25  # stopped before the neck collapsed


def test_slow_creep_just_beyond_critical_is_not_convergence():
    # At h/R = 1.35 the flow crawls for dozens of steps before the neck goes; the area barely
    # changes per step, but the curvature stays high, so it must not read as converged.
    sk = rings(1.35)
    rel = relax(build_surface(sk, resolution=60), sk, alpha=0.0)
    assert rel.stopped == "pinch"


def test_constraint_holds_beyond_critical():
    res = decode(rings(1.5), resolution=60)
    rel = res.report["relaxation"]
    assert rel["stopped"] != "pinch"
    assert rel["constrained_fraction"] > 0
    assert res.report["genus"] == 0 and res.report["boundary_loops"] == 2


def test_pinch_report_through_decode():
    res = decode(rings(1.5), alpha=0.0, resolution=60)
    assert res.report["relaxation"]["stopped"] == "pinch"
    assert res.report["relaxation"]["constrained_fraction"] == 0.0
    assert res.solid.is_watertight
