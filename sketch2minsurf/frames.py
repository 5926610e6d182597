"""Coordinate frames (docs/frames.md): the camera frame and the relative frame.

The **camera frame** is the canonical frame of every subject skeleton: x to the right, y up, z
towards the viewer, origin at the image centre, units such that the image spans x in [-1, 1]
(orthographic, so x and y map linearly to pixels; see :func:`camera_to_pixel`).

The **relative frame** is the camera frame translated so that the top-left node is the origin:
the node with the largest y and, among the nodes within :data:`TOP_TOLERANCE` of that y, the
smallest x. Versions v1 and v2 describe skeletons in it; v3 and v4 use the camera frame.

The **reading order** extends that rule to every node: the top-left node first, then the
top-left node of the rest, and so on (:func:`reading_order`). The datasets list nodes in it, so
the order of a description is one a reader of the picture can see: top to bottom, and left to
right among nodes at about the same height, as the image's rows are laid out.
"""

from __future__ import annotations

import numpy as np

from .skeleton import Skeleton

__all__ = [
    "FRAMES",
    "TOP_TOLERANCE",
    "relative_anchor",
    "reading_order",
    "to_relative",
    "to_frame",
    "camera_to_pixel",
    "pixel_to_camera",
]

FRAMES = ("camera", "relative")
#: Nodes whose y is within this distance of the largest y count as "top" (docs/frames.md).
TOP_TOLERANCE = 0.05


def relative_anchor(positions: np.ndarray) -> int:
    """Index of the top-left node of ``positions`` ``(n, 3)``: largest y, then smallest x."""
    y = positions[:, 1]
    top = np.flatnonzero(y >= y.max() - TOP_TOLERANCE)
    return int(top[np.argmin(positions[top, 0])])


def reading_order(positions: np.ndarray) -> list[int]:
    """Node indices in reading order: repeatedly the :func:`relative_anchor` of the nodes left."""
    pos = np.asarray(positions, dtype=np.float64)
    left = list(range(len(pos)))
    out: list[int] = []
    while left:
        k = left[relative_anchor(pos[left])]
        out.append(k)
        left.remove(k)
    return out


def to_relative(skeleton: Skeleton) -> Skeleton:
    """The skeleton translated so that its top-left node sits at the origin."""
    p = skeleton.positions
    return skeleton.with_positions(p - p[relative_anchor(p)])


def to_frame(skeleton: Skeleton, frame: str) -> Skeleton:
    """A camera-frame skeleton expressed in ``frame`` (``camera`` or ``relative``)."""
    if frame == "camera":
        return skeleton
    if frame == "relative":
        return to_relative(skeleton)
    raise ValueError(f"unknown frame {frame!r} (allowed: {', '.join(FRAMES)})")


def camera_to_pixel(x, y, width: int = 750, height: int = 750):
    """Camera-frame (x, y) to pixel (column, row) of a ``width`` x ``height`` image.

    x = -1 is the centre of column 0 and x = 1 the centre of column ``width - 1``; y = 1 is
    row 0. For a non-square image the vertical span is scaled by ``height / width`` so pixels
    stay square.
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64) * (width / height)
    col = (x + 1.0) / 2.0 * (width - 1)
    row = (1.0 - y) / 2.0 * (height - 1)
    return col, row


def pixel_to_camera(col, row, width: int = 750, height: int = 750):
    """Inverse of :func:`camera_to_pixel`."""
    col = np.asarray(col, dtype=np.float64)
    row = np.asarray(row, dtype=np.float64)
    x = col / (width - 1) * 2.0 - 1.0
    y = (1.0 - row / (height - 1) * 2.0) * (height / width)
    return x, y
