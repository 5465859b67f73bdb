"""``--export-particles DIR``: each frame's particles as PLY point clouds (through trimesh).

One file per swarm and frame, ``<DIR>/<swarm>_<frame:05d>.ply`` (binary little
endian), with per-vertex properties ``x y z``, ``red green blue alpha`` (uint8,
from the agents' color), ``vx vy vz``, ``density``, ``pressure``, ``id``
(float32) - readable by Houdini, Blender (PLY importers), MeshLab, ParaView and
``trimesh.load`` (the extra properties are in ``cloud.metadata["_ply_raw"]``;
:func:`read_particles` returns them as a dict of arrays).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable

import numpy as np

from ..errors import RenderError

FIELDS = ("pos", "vel", "density", "pressure", "color", "id")


def particle_path(folder, swarm_name: str, frame: int) -> Path:
    return Path(folder) / f"{swarm_name}_{int(frame):05d}.ply"


def write_particles(swarm, path) -> Path:
    """Write ``swarm``'s alive agents to the PLY file ``path`` (atomically: temp file, then rename)."""
    import trimesh
    path = Path(path)
    st = swarm.state(FIELDS)
    pos = st["pos"].astype(np.float32)
    col = np.clip(np.rint(st["color"] * 255.0), 0, 255).astype(np.uint8)
    rgba = np.concatenate([col, np.full((len(col), 1), 255, np.uint8)], axis=1)
    m = trimesh.Trimesh(vertices=pos, faces=np.zeros((0, 3), np.int64), vertex_colors=rgba, process=False,
                        validate=False)
    vel = st["vel"].astype(np.float32)
    attrs = {"vx": vel[:, 0], "vy": vel[:, 1], "vz": vel[:, 2],
             "density": st["density"].astype(np.float32), "pressure": st["pressure"].astype(np.float32),
             "id": st["id"].astype(np.float32)}
    for k, v in attrs.items():
        m.vertex_attributes[k] = np.ascontiguousarray(v)
    tmp = path.with_name(f".{path.name}.partial")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        data = m.export(file_type="ply", encoding="binary")
        tmp.write_bytes(data)
        os.replace(tmp, path)
    except OSError as e:
        raise RenderError(f"cannot write particles to {path}: {e}") from None
    return path


def read_particles(path) -> dict[str, np.ndarray]:
    """Read a file written by :func:`write_particles` back (through trimesh):
    ``pos`` (N, 3), ``vel`` (N, 3), ``color`` (N, 3) in [0, 1], ``density``, ``pressure``, ``id``."""
    import trimesh
    cloud = trimesh.load(str(path), process=False)
    raw = cloud.metadata.get("_ply_raw", {}).get("vertex", {}).get("data")
    if raw is None:
        raise RenderError(f"{path}: not a point cloud written by isoflow (no vertex properties)")
    n = len(raw)
    out = {"pos": np.asarray(cloud.vertices, np.float32).reshape(n, 3)}
    names = raw.dtype.names
    if all(k in names for k in ("vx", "vy", "vz")):
        out["vel"] = np.stack([raw["vx"], raw["vy"], raw["vz"]], axis=1).astype(np.float32)
    if all(k in names for k in ("red", "green", "blue")):
        out["color"] = np.stack([raw["red"], raw["green"], raw["blue"]], axis=1).astype(np.float32) / 255.0
    for k in ("density", "pressure"):
        if k in names:
            out[k] = np.asarray(raw[k], np.float32)
    if "id" in names:
        out["id"] = np.asarray(raw["id"]).astype(np.int64)
    return out


class ParticleExporter:
    """Writes the swarms' particles every frame into ``folder`` (``--export-particles DIR``)."""

    def __init__(self, folder, swarms: Iterable[str] | None = None):
        self.folder = Path(folder)
        if self.folder.exists() and not self.folder.is_dir():
            raise RenderError(f"--export-particles {self.folder}: exists and is not a folder")
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise RenderError(f"--export-particles {self.folder}: cannot create the folder: {e}") from None
        self.only = set(swarms) if swarms is not None else None
        self.files: list[Path] = []

    def export(self, swarms, frame: int) -> list[Path]:
        """Write one file per swarm (a Stage, a dict of swarms, or a list) for ``frame``."""
        if hasattr(swarms, "swarms"):
            swarms = swarms.swarms
        if isinstance(swarms, dict):
            swarms = list(swarms.values())
        out = []
        for s in swarms:
            if self.only is not None and s.name not in self.only:
                continue
            out.append(write_particles(s, particle_path(self.folder, s.name, frame)))
        self.files.extend(out)
        return out
