"""Render a sketch and show it inline in a Jupyter notebook: ``isoflow.notebook.show(...)``.

::

    import isoflow.notebook
    isoflow.notebook.show("two_drops", preset="two_drops_stick", seconds=4, size=(480, 270))

The video (MP4, or a GIF with ``format="gif"``, or WebM) is rendered off-screen exactly
as ``isoflow render`` does, then embedded in the notebook as a data URI, so the notebook
keeps it when saved. The returned :class:`Shown` displays itself (``_repr_html_``, no
IPython import needed) and keeps the path, the frame count and the timing.
"""
from __future__ import annotations

import base64
import html
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

MIME = {".mp4": "video/mp4", ".webm": "video/webm", ".gif": "image/gif"}


@dataclass
class Shown:
    """A rendered video that a notebook shows inline (its bytes are kept: the temporary file
    is gone; ``path`` is the file kept where ``output`` was given, else None)."""
    data: bytes
    name: str               # the file name, whose extension gives the format
    frames: int
    seconds: float          # wall time of the render
    fps: float
    width: int
    height: int
    path: Path | None = None

    def _repr_html_(self) -> str:
        mime = MIME[Path(self.name).suffix.lower()]
        b64 = base64.b64encode(self.data).decode("ascii")
        title = html.escape(f"{self.name}: {self.frames} frames at {self.fps:g} fps")
        if mime == "image/gif":
            return f'<img src="data:{mime};base64,{b64}" width="{self.width}" title="{title}"/>'
        return (f'<video controls autoplay loop muted playsinline width="{self.width}" title="{title}">'
                f'<source src="data:{mime};base64,{b64}" type="{mime}"/></video>')

    def __repr__(self) -> str:
        return f"Shown({self.name!r}, {self.frames} frames, {self.width}x{self.height}, {len(self.data)} bytes)"


def show(sketch: str | None = None, *, preset: str | None = None, sets: Iterable[str] = (),
         frames: int | None = None, seconds: float | None = None, size: tuple[int, int] | None = None,
         fps: int | None = None, seed: int = 0, format: str = "mp4", output=None, arch: str | None = None) -> Shown:
    """Render ``sketch`` (a name or a path; default the preset's, else two_drops) and return a
    :class:`Shown` that displays inline. ``sets``: ``key=value`` strings as ``--set``;
    ``output``: where to keep the file (default a temporary file); ``format``: mp4, webm, gif.
    Errors are the same :class:`~isoflow.IsoflowError` as on the command line."""
    from . import backend
    from .errors import RenderError
    from .output import render_to_file
    from .runner import Runner
    fmt = str(format).lower().lstrip(".")
    if "." + fmt not in MIME:
        raise RenderError(f"isoflow.notebook.show(format={format!r}): expected one of mp4, webm, gif")
    backend.init(arch, seed=seed)
    over = {}
    if size is not None:
        over["render.width"], over["render.height"] = int(size[0]), int(size[1])
    if fps is not None:
        over["render.fps"] = int(fps)
    if frames is not None:
        over["render.frames"] = int(frames)
    elif seconds is not None:
        over["render.seconds"], over["render.frames"] = float(seconds), 0
    run = Runner(sketch, preset, list(sets), over, seed=seed)
    with tempfile.TemporaryDirectory(prefix="isoflow-notebook-") as tmp:
        out = Path(output) if output is not None else Path(tmp) / f"{run.name}.{fmt}"
        res = render_to_file(run, out, progress=False)
        if res.path is None:
            raise RenderError(f"{out}: interrupted before the first frame; nothing to show")
        data = Path(res.path).read_bytes()
    w, h = run.sketch.render.size
    return Shown(data, Path(res.path).name, res.frames, res.seconds, float(run.sketch.render.fps), w, h,
                 Path(res.path) if output is not None else None)
