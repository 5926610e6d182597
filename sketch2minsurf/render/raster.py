"""Off-screen VTK rasterisation of a camera-frame mesh: grayscale shading and a depth image.

One :class:`Rasterizer` holds a VTK render window for the life of a process and swaps the mesh
in for every subject, because opening a window costs far more than drawing into one. The camera
is fixed to the camera frame of docs/frames.md: orthographic, looking down -z from +z, y up, and
a parallel scale of ``size / (size - 1)`` so that x = -1 and x = 1 fall on the *centres* of the
first and last pixel columns (:func:`sketch2minsurf.frames.camera_to_pixel`).

Without a display VTK's wheel falls back to EGL by itself (the system's libEGL with Mesa's
software rasteriser: Debian packages ``libegl1 libegl-mesa0 libgl1-mesa-dri``), but it first
tries X and logs a warning; naming the EGL window class up front skips that try. Set
``VTK_DEFAULT_OPENGL_WINDOW`` yourself to choose another back end.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

__all__ = ["Buffers", "Rasterizer", "get_rasterizer"]

# The camera sits this far up the z axis; the scene always fits in |z| < _DEPTH.
_EYE = 50.0
_DEPTH = 20.0


@dataclass(frozen=True)
class Buffers:
    """What one draw returns, rows top to bottom.

    gray : (h, w) float in [0, 1], the lit surface (undefined where ``mask`` is False)
    depth : (h, w) float, camera-frame z of the nearest surface (``-inf`` on background)
    mask : (h, w) bool, pixels covered by the surface
    """

    gray: np.ndarray
    depth: np.ndarray
    mask: np.ndarray


def _import_vtk():
    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    try:
        import vtk  # noqa: F401
        from vtkmodules.util import numpy_support
    except ImportError as e:  # optional heavy dependency: fail only when rendering is asked for
        raise ImportError(
            "rendering needs VTK; install it with `.venv/bin/pip install -e '.[data]'` (the vtk wheel)"
        ) from e
    return vtk, numpy_support


class Rasterizer:
    """A reusable off-screen window of ``size`` x ``size`` pixels."""

    def __init__(self, size: int = 750) -> None:
        vtk, self._np = _import_vtk()
        self._vtk = vtk
        self.size = size
        ren = vtk.vtkRenderer()
        ren.SetBackground(1.0, 1.0, 1.0)
        ren.AutomaticLightCreationOff()
        ren.SetTwoSidedLighting(True)  # the inside of a tube shows through its open ends
        # A key light from the upper left and a soft fill from the viewer: enough to read form.
        key = vtk.vtkLight()
        key.SetLightTypeToSceneLight()
        key.SetPosition(-0.9 * _EYE, 1.2 * _EYE, 1.5 * _EYE)
        key.SetFocalPoint(0, 0, 0)
        key.SetIntensity(0.8)
        fill = vtk.vtkLight()
        fill.SetLightTypeToSceneLight()
        fill.SetPosition(0.3 * _EYE, -0.2 * _EYE, _EYE)
        fill.SetFocalPoint(0, 0, 0)
        fill.SetIntensity(0.35)
        ren.AddLight(key)
        ren.AddLight(fill)
        cam = ren.GetActiveCamera()
        cam.ParallelProjectionOn()
        cam.SetPosition(0, 0, _EYE)
        cam.SetFocalPoint(0, 0, 0)
        cam.SetViewUp(0, 1, 0)
        cam.SetParallelScale(size / (size - 1))
        cam.SetClippingRange(_EYE - _DEPTH, _EYE + _DEPTH)
        win = vtk.vtkRenderWindow()
        win.SetOffScreenRendering(True)
        win.SetSize(size, size)
        win.SetMultiSamples(0)  # an exact z-buffer; line art is anti-aliased separately
        win.AddRenderer(ren)
        self._ren, self._win = ren, win
        self._poly = vtk.vtkPolyData()
        mapper = vtk.vtkPolyDataMapper()
        mapper.SetInputData(self._poly)
        actor = vtk.vtkActor()
        actor.SetMapper(mapper)
        prop = actor.GetProperty()
        prop.SetColor(1.0, 1.0, 1.0)
        prop.SetAmbient(0.12)
        prop.SetDiffuse(0.88)
        prop.SetSpecular(0.08)
        prop.SetSpecularPower(20)
        prop.SetInterpolationToPhong()
        ren.AddActor(actor)
        self._mapper = mapper
        self._rgb = vtk.vtkUnsignedCharArray()
        self._z = vtk.vtkFloatArray()

    def draw(self, vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray) -> Buffers:
        """Rasterise a camera-frame triangle mesh with per-vertex ``normals``."""
        vtk, nps = self._vtk, self._np
        v = np.ascontiguousarray(vertices, dtype=np.float64)
        if v.size and np.abs(v[:, 2]).max() >= _DEPTH:
            raise ValueError(f"mesh depth {np.abs(v[:, 2]).max():.3g} exceeds the camera's range {_DEPTH}")
        pts = vtk.vtkPoints()
        pts.SetData(nps.numpy_to_vtk(v, deep=True))
        f = np.asarray(faces, dtype=np.int64)
        cells = vtk.vtkCellArray()
        offsets = np.arange(0, 3 * len(f) + 1, 3, dtype=np.int64)
        cells.SetData(nps.numpy_to_vtkIdTypeArray(offsets, deep=True),
                      nps.numpy_to_vtkIdTypeArray(f.ravel().copy(), deep=True))
        self._poly.SetPoints(pts)
        self._poly.SetPolys(cells)
        nrm = nps.numpy_to_vtk(np.ascontiguousarray(normals, dtype=np.float64), deep=True)
        nrm.SetName("Normals")
        self._poly.GetPointData().SetNormals(nrm)
        self._poly.Modified()
        self._win.Render()
        n = self.size
        # Read the back buffer straight into reused arrays: a tenth of the cost of a
        # vtkWindowToImageFilter, which copies through an image pipeline.
        self._win.GetPixelData(0, 0, n - 1, n - 1, 0, self._rgb, 0)
        rgb = nps.vtk_to_numpy(self._rgb).reshape(n, n, 3)
        self._win.GetZbufferData(0, 0, n - 1, n - 1, self._z)
        zb = nps.vtk_to_numpy(self._z).reshape(n, n)
        # VTK images start at the bottom row; flip to the usual top-first order.
        rgb, zb = rgb[::-1], zb[::-1]
        mask = zb < 1.0
        near, far = _EYE - _DEPTH, _EYE + _DEPTH
        depth = np.where(mask, _EYE - (near + zb * (far - near)), -np.inf)
        gray = rgb.astype(np.float64).mean(axis=2) / 255.0
        return Buffers(gray, depth, mask)


_CACHE: dict[int, Rasterizer] = {}


def get_rasterizer(size: int = 750) -> Rasterizer:
    """The process's rasterizer for ``size`` (created on first use)."""
    if size not in _CACHE:
        _CACHE[size] = Rasterizer(size)
    return _CACHE[size]
