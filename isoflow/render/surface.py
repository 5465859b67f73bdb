"""The ``surface`` style and surface export: a triangle mesh of a swarm through pysplashsurf.

splashsurf (Löschner et al., the SPlisHSPlasH group; PyPI ``pysplashsurf``) reconstructs the
iso-surface of the SPH "color field" of the agents with marching cubes on a sparse grid,
optionally smoothing the mesh with its weighted Laplacian smoothing; it is multi-threaded
Rust, so it is used as is rather than written again here. The parameters are
``render.surface_*`` Params (lengths in multiples of the agent radius, as splashsurf takes
them). The mesh is drawn by the renderer's mesh kernel (flat-lit, depth-tested), and
:class:`SurfaceExporter` writes one binary PLY per swarm and frame with the agents'
velocity interpolated to the vertices (``velocity_x``, ``velocity_y``, ``velocity_z``
vertex properties, which Blender's and Houdini's PLY readers import as attributes;
trimesh keeps them in ``metadata['_ply_raw']``).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import RenderError


def agent_radius(swarm, settings, radius_scale: float = 1.0) -> float:
    """The drawn radius of the swarm's first agent (its ``size``, else ``render.point_size``)."""
    size = float(swarm.f1[3, 0]) if swarm.n else 0.0   # row SIZE
    return (size if size > 0.0 else float(settings.point_size)) * float(settings.point_scale) * radius_scale


def reconstruct(swarm, settings, radius_scale: float = 1.0):
    """The surface of ``swarm``'s agents: ``(vertices (V, 3) f32, faces (F, 3) i32, velocity (V, 3) f32)``.

    Empty arrays when the swarm has no agents or splashsurf finds no surface.
    """
    try:
        import pysplashsurf
    except ImportError:
        raise RenderError("style 'surface' needs pysplashsurf: pip install pysplashsurf "
                          "(a dependency of isoflow: reinstall with pip install -e .)") from None
    empty = (np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32), np.zeros((0, 3), np.float32))
    if swarm.n == 0:
        return empty
    pos = np.ascontiguousarray(swarm.get("pos"), np.float32)
    vel = np.ascontiguousarray(swarm.get("vel"), np.float32)
    r = agent_radius(swarm, settings, radius_scale)
    if not r > 0:
        raise RenderError(f"swarm {swarm.name!r}: style 'surface' needs a radius above 0 (render.point_size, "
                          f"render.point_scale or the agents' size)")
    try:
        mesh, _ = pysplashsurf.reconstruction_pipeline(
            pos, attributes_to_interpolate={"velocity": vel}, particle_radius=r,
            rest_density=float(swarm.rest_density or 1000.0),
            smoothing_length=float(settings.surface_smoothing_length), cube_size=float(settings.surface_cube_size),
            iso_surface_threshold=float(settings.surface_iso),
            mesh_smoothing_iters=int(settings.surface_smoothing_iters) or None,
            mesh_smoothing_weights=True, mesh_cleanup=True)
    except Exception as e:   # splashsurf raises plain exceptions for degenerate input
        raise RenderError(f"swarm {swarm.name!r}: surface reconstruction failed ({type(e).__name__}: {e})") from None
    v = np.ascontiguousarray(mesh.mesh.vertices, np.float32).reshape(-1, 3)
    f = np.ascontiguousarray(mesh.mesh.triangles, np.int64).reshape(-1, 3).astype(np.int32)
    if len(v) == 0 or len(f) == 0:
        return empty
    va = np.ascontiguousarray(mesh.point_attributes.get("velocity", np.zeros_like(v)), np.float32).reshape(-1, 3)
    return v, f, va


def write_surface(path, vertices, faces, velocity) -> Path:
    """One binary PLY with the velocity as vertex properties (written whole, then renamed)."""
    import trimesh
    path = Path(path)
    tm = trimesh.Trimesh(vertices, faces, process=False)
    for i, c in enumerate("xyz"):
        tm.vertex_attributes[f"velocity_{c}"] = np.asarray(velocity[:, i], np.float32)
    data = trimesh.exchange.ply.export_ply(tm, encoding="binary", include_attributes=True)
    tmp = path.with_name(path.name + ".part")
    tmp.write_bytes(data)
    tmp.replace(path)
    return path


class SurfaceExporter:
    """Writes ``<swarm>_<frame>.ply`` surface meshes into ``directory`` (``isoflow render --export-surface``)."""

    def __init__(self, directory, settings):
        self.dir = Path(directory)
        if self.dir.exists() and not self.dir.is_dir():
            raise RenderError(f"--export-surface {self.dir}: exists and is not a folder")
        self.dir.mkdir(parents=True, exist_ok=True)
        self.settings = settings
        self.files: list[Path] = []

    def export(self, swarms, frame: int) -> None:
        for sw in swarms:
            v, f, vel = reconstruct(sw, self.settings)
            self.files.append(write_surface(self.dir / f"{sw.name}_{frame:05d}.ply", v, f, vel))

    def remove(self) -> None:
        """Delete what this exporter wrote (a render that failed leaves nothing half-written)."""
        for p in self.files:
            p.unlink(missing_ok=True)
        self.files.clear()
