"""Camera (preset table ``[camera]``): where we look from, and the matrices the renderer uses.

Conventions: world space is right-handed with **y up**; the camera looks down
its own ``-z`` axis, ``+x`` is to the right of the image and ``+y`` to its top
(OpenGL conventions). Image coordinates returned by :meth:`Camera.project` are
pixels from the **top-left** corner (``x`` right, ``y`` down), the way the
image rows are stored: pixel ``(row i, column j)`` covers ``[j, j+1) x [i, i+1)``
and its centre is ``(j + 0.5, i + 0.5)``.

``fov`` is the *vertical* field of view; ``ortho_size`` is the *height* of the
orthographic view volume in world units. Depth is the distance along the view
axis (positive in front of the camera), which is also what the renderer's
depth buffer and the ``depth_fog`` shader use.

:meth:`orbit`, :meth:`zoom` and :meth:`pan` move the camera for the live window
(:mod:`isoflow.render.window`); they write the Params, so a saved preset keeps
the view.
"""
from __future__ import annotations

import math

import numpy as np

from ..errors import ParamError
from ..params import Param, Parametrized


def _normalize(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else v


def _rotate(v: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' rotation of ``v`` by ``angle`` radians about the unit ``axis``."""
    c, s = math.cos(angle), math.sin(angle)
    return v * c + np.cross(axis, v) * s + axis * float(np.dot(axis, v)) * (1.0 - c)


class Camera(Parametrized):
    """A pinhole (perspective) or orthographic camera looking from ``position`` at ``target``."""

    param_prefix = "camera"

    position = Param((0.0, 1.0, 4.0), min=-1e6, max=1e6, doc="eye position (world units)")
    target = Param((0.0, 0.5, 0.0), min=-1e6, max=1e6, doc="point looked at; orbit and zoom turn around it")
    up = Param((0.0, 1.0, 0.0), min=-1.0, max=1.0, doc="world direction shown upwards in the image")
    fov = Param(45.0, min=1.0, max=170.0, doc="vertical field of view in degrees (perspective)")
    near = Param(0.01, min=1e-6, max=1e6, doc="near clipping distance: nothing closer is drawn")
    far = Param(1000.0, min=1e-5, max=1e9, doc="far clipping distance: nothing farther is drawn")
    projection = Param("perspective", choices=("perspective", "orthographic"),
                       doc="perspective (fov) or orthographic (ortho_size)")
    ortho_size = Param(2.0, min=1e-6, max=1e6, doc="height of the orthographic view in world units")

    # -- basis ---------------------------------------------------------------------
    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(eye, right, up, forward) as float64 unit vectors (forward points at the target)."""
        eye = np.asarray(self.position, np.float64)
        fwd = np.asarray(self.target, np.float64) - eye
        if not np.linalg.norm(fwd) > 1e-12:
            raise ParamError(f"camera.position = camera.target = {self.position}: the camera must look "
                             f"somewhere; move camera.position away from camera.target")
        fwd = _normalize(fwd)
        up = np.asarray(self.up, np.float64)
        if not np.linalg.norm(up) > 0:
            raise ParamError("camera.up = (0, 0, 0): give the direction that should point up in the image")
        right = np.cross(fwd, _normalize(up))
        if np.linalg.norm(right) < 1e-6:  # looking straight along up: pick any sideways axis
            alt = np.array([0.0, 0.0, -1.0]) if abs(fwd[1]) > 0.9 else np.array([0.0, 1.0, 0.0])
            right = np.cross(fwd, alt)
        right = _normalize(right)
        true_up = np.cross(right, fwd)
        return eye, right, true_up, fwd

    @property
    def distance(self) -> float:
        """Distance from the eye to the target."""
        return float(np.linalg.norm(np.subtract(self.target, self.position)))

    # -- matrices ------------------------------------------------------------------
    def view_matrix(self) -> np.ndarray:
        """4x4 world-to-view matrix (float64); view space looks down -z, y up."""
        eye, r, u, f = self.basis()
        m = np.eye(4)
        m[0, :3], m[1, :3], m[2, :3] = r, u, -f
        m[:3, 3] = -m[:3, :3] @ eye
        return m

    def projection_matrix(self, aspect: float) -> np.ndarray:
        """4x4 OpenGL-style view-to-clip matrix for ``aspect`` = width / height."""
        n, fa = float(self.near), float(self.far)
        if fa <= n:
            raise ParamError(f"camera.far = {fa:g} must be larger than camera.near = {n:g}")
        p = np.zeros((4, 4))
        if self.projection == "perspective":
            t = 1.0 / math.tan(math.radians(self.fov) * 0.5)
            p[0, 0], p[1, 1] = t / aspect, t
            p[2, 2], p[2, 3] = (fa + n) / (n - fa), 2.0 * fa * n / (n - fa)
            p[3, 2] = -1.0
        else:
            h = float(self.ortho_size) * 0.5
            p[0, 0], p[1, 1] = 1.0 / (h * aspect), 1.0 / h
            p[2, 2], p[2, 3] = -2.0 / (fa - n), -(fa + n) / (fa - n)
            p[3, 3] = 1.0
        return p

    def pixels_per_unit(self, height: int) -> float:
        """Perspective: pixels per world unit at depth 1; orthographic: pixels per world unit."""
        if self.projection == "perspective":
            return 0.5 * float(height) / math.tan(math.radians(self.fov) * 0.5)
        return float(height) / float(self.ortho_size)

    def view_height(self) -> float:
        """Height of the view (world units) at the target's distance."""
        if self.projection == "perspective":
            return 2.0 * self.distance * math.tan(math.radians(self.fov) * 0.5)
        return float(self.ortho_size)

    def project(self, points, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
        """Image positions of world ``points`` (N, 3) in a ``width`` x ``height`` image.

        Returns ``(xy, depth)``: ``xy`` (N, 2) in pixels from the top-left corner
        (x right, y down; NaN for points outside the near/far range, e.g. behind
        the camera), ``depth`` (N,) the distance along the view axis. These are
        exactly the positions the renderer draws particle centres at.
        """
        pts = np.asarray(points, np.float64).reshape(-1, 3)
        v = pts @ self.view_matrix()[:3, :3].T + self.view_matrix()[:3, 3]
        depth = -v[:, 2]
        k = self.pixels_per_unit(height)
        with np.errstate(divide="ignore", invalid="ignore"):
            if self.projection == "perspective":
                x = 0.5 * width + k * v[:, 0] / depth
                y_up = 0.5 * height + k * v[:, 1] / depth
            else:
                x = 0.5 * width + k * v[:, 0]
                y_up = 0.5 * height + k * v[:, 1]
        xy = np.stack([x, height - y_up], axis=1)
        xy[~((depth > self.near) & (depth < self.far))] = np.nan
        return xy, depth

    # -- interaction -----------------------------------------------------------------
    def orbit(self, dyaw: float, dpitch: float) -> None:
        """Turn the eye about the target: ``dyaw`` radians about ``up`` (positive:
        counter-clockwise seen from above), ``dpitch`` radians upwards (positive: the
        eye rises). The pitch stops 1 degree short of straight up or down.
        """
        eye, _, _, _ = self.basis()
        tgt = np.asarray(self.target, np.float64)
        up = _normalize(np.asarray(self.up, np.float64))
        off = _rotate(eye - tgt, up, float(dyaw))
        dist = float(np.linalg.norm(off))
        elev = math.asin(max(-1.0, min(1.0, float(np.dot(off / dist, up)))))
        lim = math.radians(89.0)
        new = max(-lim, min(lim, elev + float(dpitch)))
        axis = np.cross(off, up)
        if np.linalg.norm(axis) > 1e-12 and new != elev:
            off = _rotate(off, _normalize(axis), new - elev)
        self.position = tuple(float(c) for c in tgt + off)

    def zoom(self, factor: float) -> None:
        """Scale the eye's distance to the target (and ``ortho_size``) by ``factor``; < 1 zooms in."""
        factor = float(factor)
        if not factor > 0:
            raise ParamError(f"camera zoom factor = {factor:g} must be > 0")
        eye, tgt = np.asarray(self.position, np.float64), np.asarray(self.target, np.float64)
        off = (eye - tgt) * factor
        if np.linalg.norm(off) < 1e-5:
            off = _normalize(eye - tgt) * 1e-5
        self.position = tuple(float(c) for c in tgt + off)
        self.ortho_size = min(1e6, max(1e-6, float(self.ortho_size) * factor))

    def pan(self, dx: float, dy: float) -> None:
        """Slide eye and target sideways by ``dx`` (right) and ``dy`` (up), in fractions of the
        view height at the target (so a mouse drag of ``p`` pixels is ``p / image_height``).
        """
        _, r, u, _ = self.basis()
        shift = (r * float(dx) + u * float(dy)) * self.view_height()
        self.position = tuple(float(c) for c in np.asarray(self.position) + shift)
        self.target = tuple(float(c) for c in np.asarray(self.target) + shift)

    def look_at_bounds(self, lo, hi, *, margin: float = 1.1) -> None:
        """Aim at the centre of the box ``lo``..``hi`` and back off until it fits the view."""
        lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
        c = 0.5 * (lo + hi)
        radius = 0.5 * float(np.linalg.norm(hi - lo)) * margin
        eye, _, _, f = self.basis()
        if self.projection == "perspective":
            d = radius / math.sin(math.radians(self.fov) * 0.5)
        else:
            d = max(radius * 2.0, 1e-3)
            self.ortho_size = max(1e-6, 2.0 * radius)
        self.target = tuple(float(x) for x in c)
        self.position = tuple(float(x) for x in c - f * d)
