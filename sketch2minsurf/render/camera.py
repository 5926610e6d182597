"""Cameras: sampling a view of a world-frame subject and fitting it into the camera frame.

A :class:`Camera` is an orthographic view given by ``azimuth`` and ``elevation`` (degrees, the
direction the camera looks *from*, z up in the world) and an image-plane ``roll``. Applying it
rotates world coordinates so that x points right, y up and z towards the viewer (the camera
frame of docs/frames.md). :func:`fit_to_view` then scales and centres the rotated skeleton
uniformly so that its decoded surface fills ``fill`` of the half-width of the image: the result
*is* the camera-frame skeleton, the ground truth the descriptions are written from, and the
renderer draws it with the fixed camera of :func:`sketch2minsurf.frames.camera_to_pixel`
(x = -1 at the centre of column 0, x = 1 at the centre of column 749, y = 1 at the centre of
row 0).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Mapping

import numpy as np

from ..skeleton import SOLID, Skeleton
from ..settings import reject_unknown_keys

__all__ = ["Camera", "CameraRanges", "sample_camera", "fit_to_view", "surface_extent_points", "view_rotation"]


@dataclass(frozen=True)
class Camera:
    """An orthographic view: where it looks from (degrees) and its roll in the image plane."""

    azimuth: float = 0.0
    elevation: float = 0.0
    roll: float = 0.0

    def to_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}


@dataclass(frozen=True)
class CameraRanges:
    """The ranges cameras are sampled from (``params.yaml``: ``renders.camera``)."""

    azimuth: tuple[float, float] = field(default=(0.0, 360.0), metadata={"help": "degrees"})
    elevation: tuple[float, float] = field(default=(15.0, 60.0), metadata={"help": "degrees above the horizon"})
    roll: tuple[float, float] = field(default=(-8.0, 8.0), metadata={"help": "degrees in the image plane"})
    fill: tuple[float, float] = field(
        default=(0.7, 0.85), metadata={"help": "half-extent of the surface in the image, of 1"}
    )
    min_node_gap_px: float = field(
        default=14.0,
        metadata={"help": "resample the view while two nodes project closer than this (pixels)"},
    )
    attempts: int = field(default=20, metadata={"help": "views tried before keeping the best one"})

    def __post_init__(self) -> None:
        for name in ("azimuth", "elevation", "roll", "fill"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise ValueError(f"camera range {name} = [{lo}, {hi}]: low must be <= high")
        lo, hi = self.fill
        if not 0 < lo <= hi <= 0.95:
            raise ValueError(f"camera fill [{lo}, {hi}] must lie in (0, 0.95] so the surface stays in view")
        if not -90 <= self.elevation[0] <= self.elevation[1] <= 90:
            raise ValueError(f"camera elevation {self.elevation} must lie in [-90, 90]")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "CameraRanges":
        reject_unknown_keys(cls, d, "unknown camera setting(s)")
        kw = {k: (tuple(v) if isinstance(v, (list, tuple)) else v) for k, v in d.items()}
        return cls(**kw)


def view_rotation(camera: Camera) -> np.ndarray:
    """(3, 3) rotation taking world (z up) to camera axes: rows are camera x, y, z in world."""
    az, el, roll = np.radians([camera.azimuth, camera.elevation, camera.roll])
    # z_cam points from the scene towards the camera.
    zc = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    up = np.array([0.0, 0.0, 1.0])
    if abs(zc @ up) > 0.999:  # looking straight down: any horizontal x will do
        up = np.array([0.0, 1.0, 0.0])
    xc = np.cross(up, zc)
    xc /= np.linalg.norm(xc)
    yc = np.cross(zc, xc)
    c, s = np.cos(roll), np.sin(roll)
    xr, yr = c * xc + s * yc, -s * xc + c * yc
    return np.stack([xr, yr, zc])


def surface_extent_points(skeleton: Skeleton) -> tuple[np.ndarray, np.ndarray]:
    """Points and radii whose balls cover the decoded surface: nodes, mid-edges, offlink shifts
    and the prolongations the decoder adds past open ends (1.5 sizes along the edge)."""
    pos, sz = skeleton.positions, skeleton.sizes
    pts, rad = [pos], [sz]
    deg = skeleton.degree()
    for (a, b), t in zip(skeleton.edges.tolist(), skeleton.edge_types.tolist()):
        pts.append(((pos[a] + pos[b]) / 2)[None])
        rad.append(np.array([max(sz[a], sz[b]) + min(sz[a], sz[b])]))  # room for an offlink shift
        for n, m in ((a, b), (b, a)):
            if t == SOLID and deg[n] == 1:
                u = (pos[n] - pos[m]) / np.linalg.norm(pos[n] - pos[m])
                pts.append((pos[n] + 1.5 * sz[n] * u)[None])
                rad.append(np.array([sz[n]]))
    return np.concatenate(pts), np.concatenate(rad)


def _fit(skeleton: Skeleton, R: np.ndarray, fill: float) -> Skeleton:
    pts, rad = surface_extent_points(skeleton)
    p = pts @ R.T
    lo = (p - rad[:, None]).min(axis=0)
    hi = (p + rad[:, None]).max(axis=0)
    centre = (lo + hi) / 2
    half = max(float((hi - lo)[:2].max()) / 2, 1e-9)
    scale = fill / half
    pos = (skeleton.positions @ R.T - centre) * scale
    return Skeleton(pos, skeleton.sizes * scale, skeleton.edges, skeleton.edge_types, skeleton.operators)


def fit_to_view(skeleton: Skeleton, camera: Camera, fill: float = 0.8) -> Skeleton:
    """The camera-frame skeleton: ``skeleton`` rotated by ``camera``, centred (in x, y and z) and
    scaled uniformly (sizes too) so that its surface spans ``fill`` of the half-width."""
    return _fit(skeleton, view_rotation(camera), fill)


def _min_gap_px(sk: Skeleton) -> float:
    xy = sk.positions[:, :2] * (749 / 2)
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(len(xy)) * 1e9
    return float(d.min())


def sample_camera(
    skeleton: Skeleton, rng: np.random.Generator, ranges: CameraRanges = CameraRanges()
) -> tuple[Camera, Skeleton]:
    """Draw a view of ``skeleton`` from ``ranges``, re-drawing views where nodes project on top
    of each other (an edge-on view hides the structure); returns the camera and the camera-frame
    skeleton. After ``ranges.attempts`` draws the view with the widest node gap is kept."""
    best: tuple[float, Camera, Skeleton] | None = None
    for _ in range(max(1, ranges.attempts)):
        cam = Camera(
            float(rng.uniform(*ranges.azimuth)),
            float(rng.uniform(*ranges.elevation)),
            float(rng.uniform(*ranges.roll)),
        )
        sk = fit_to_view(skeleton, cam, float(rng.uniform(*ranges.fill)))
        gap = _min_gap_px(sk) if sk.n_nodes > 1 else np.inf
        if best is None or gap > best[0]:
            best = (gap, cam, sk)
        if gap >= ranges.min_node_gap_px:
            break
    assert best is not None
    return best[1], best[2]
