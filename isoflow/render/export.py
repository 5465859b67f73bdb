"""``--export-particles DIR``: each frame's particles as PLY point clouds (through trimesh).

One file per swarm and frame, ``<DIR>/<swarm>_<frame:05d>.ply`` (binary little
endian, empty swarms too), with per-vertex properties ``x y z``, ``red green blue alpha`` (uint8,
from the agents' color), ``vx vy vz``, ``density``, ``pressure``, ``id``
(float32) - readable by Houdini, Blender (PLY importers), MeshLab, ParaView and
``trimesh.load`` (the extra properties are in ``cloud.metadata["_ply_raw"]``;
:func:`read_particles` returns them as a dict of arrays).
"""
from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Iterable

import numpy as np

from ..errors import RenderError

FIELDS = ("pos", "vel", "density", "pressure", "color", "id")


def particle_path(folder, swarm_name: str, frame: int) -> Path:
    return Path(folder) / f"{swarm_name}_{int(frame):05d}.ply"


_PLY_FIELDS = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"),
               ("alpha", "u1"), ("vx", "<f4"), ("vy", "<f4"), ("vz", "<f4"), ("density", "<f4"),
               ("pressure", "<f4"), ("id", "<f4")]
_PLY_TYPES = {"<f4": "float", "u1": "uchar"}


def write_particles(swarm, path) -> Path:
    """Write ``swarm``'s alive agents to the PLY file ``path`` (atomically: temp file, then rename).

    The binary PLY is written here with numpy (a header and one structured array), not through
    trimesh: trimesh cannot export a cloud of zero points with colors, and a swarm is empty
    on some frames (a tap before it opens). Every file has the same properties."""
    path = Path(path)
    st = swarm.state(FIELDS)
    n = len(st["pos"])
    rec = np.zeros(n, dtype=_PLY_FIELDS)
    pos, vel = st["pos"].reshape(n, 3), st["vel"].reshape(n, 3)
    col = np.clip(np.rint(st["color"].reshape(n, 3) * 255.0), 0, 255).astype(np.uint8)
    for i, k in enumerate("xyz"):
        rec[k] = pos[:, i]
        rec["v" + k] = vel[:, i]
    for i, k in enumerate(("red", "green", "blue")):
        rec[k] = col[:, i]
    rec["alpha"] = 255
    for k in ("density", "pressure", "id"):
        rec[k] = np.asarray(st[k]).reshape(n)
    header = ["ply", "format binary_little_endian 1.0", "comment isoflow particles", f"element vertex {n}"]
    header += [f"property {_PLY_TYPES[t]} {k}" for k, t in _PLY_FIELDS]
    header += ["end_header", ""]
    tmp = path.with_name(f".{path.name}.partial")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_bytes("\n".join(header).encode("ascii") + rec.tobytes())
        os.replace(tmp, path)
    except OSError as e:
        raise RenderError(f"cannot write particles to {path}: {e.strerror or e}") from None
    return path


def read_particles(path) -> dict[str, np.ndarray]:
    """Read a file written by :func:`write_particles` back (through trimesh):
    ``pos`` (N, 3), ``vel`` (N, 3), ``color`` (N, 3) in [0, 1], ``density``, ``pressure``, ``id``."""
    import trimesh
    with open(path, "rb") as fh:
        head = fh.read(1024)
    if b"\nelement vertex 0\n" in head.split(b"end_header")[0]:   # trimesh loads it as an empty Scene
        empty = np.zeros((0, 3), np.float32)
        return {"pos": empty, "vel": empty.copy(), "color": empty.copy(), "density": np.zeros(0, np.float32),
                "pressure": np.zeros(0, np.float32), "id": np.zeros(0, np.int64)}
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
    """Writes the swarms' particles every frame into ``folder`` (``--export-particles DIR``).

    ``staged=True`` (a render): the files go to a hidden folder inside ``folder`` and
    :meth:`commit` moves them into place together (removing files of an earlier export of
    the same swarms that this one did not write again); :meth:`abort` deletes them, an
    earlier export stays as it was (:class:`~isoflow.render.staging.StagedFolder`)."""

    def __init__(self, folder, swarms: Iterable[str] | None = None, *, staged: bool = False):
        self.folder = Path(folder)
        if self.folder.exists() and not self.folder.is_dir():
            raise RenderError(f"--export-particles {self.folder}: exists and is not a folder")
        self.stage = None
        if staged:
            from .staging import StagedFolder
            self.stage = StagedFolder(self.folder, re.compile(r"(.+)_-?\d{5,}\.ply"), "particle files")
        else:
            try:
                self.folder.mkdir(parents=True, exist_ok=True)
            except OSError as e:
                raise RenderError(f"--export-particles {self.folder}: cannot create the folder: "
                                  f"{e.strerror or e}") from None
        self.only = set(swarms) if swarms is not None else None
        self.files: list[Path] = []
        self.swarm_names: set[str] = set()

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
            final = particle_path(self.folder, s.name, frame)
            self.swarm_names.add(s.name)
            where = self.stage.path(final.name) if self.stage is not None else final
            write_particles(s, where)
            out.append(final)
        self.files.extend(out)
        return out

    def commit(self) -> list[Path]:
        """Staged: move the files into place (stale files of the exported swarms removed)."""
        if self.stage is not None:
            alt = "|".join(re.escape(n) for n in sorted(self.swarm_names)) or "(?!)"
            self.stage.owned = re.compile(rf"(?:{alt})_-?\d{{5,}}\.ply")
            self.stage.commit()
        return self.files

    def abort(self) -> None:
        """Delete the files this export wrote (staged: an earlier export stays untouched)."""
        if self.stage is not None:
            self.stage.abort()
        else:
            for p in self.files:
                try:
                    p.unlink()
                except FileNotFoundError:
                    pass
        self.files = []
