"""``isoflow render``: a built sketch to an MP4 or a PNG sequence, off-screen.

Frame ``i`` shows the state after ``i`` frames of simulation: frame 0 is what
``setup()`` built. The rendering itself (backends, writers, Ctrl-C handling,
temporary files) lives in :func:`isoflow.render.render_frames`.
"""
from __future__ import annotations

import sys
from pathlib import Path

from .errors import RenderError


def default_output(runner) -> Path:
    name = runner.name + (f"_{runner.preset.name}" if runner.preset is not None else "")
    return Path("renders") / f"{name}.mp4"


def render_to_file(runner, output=None, *, progress: bool = True, export_dir=None, frames: int | None = None,
                   adapters=None, surface_dir=None):
    """Render every frame of ``runner``'s sketch to ``output`` (default :func:`default_output`).

    Returns the :class:`~isoflow.render.RenderResult`. Ctrl-C (KeyboardInterrupt, also one
    raised by the sketch's draw()) stops early: the frames so far make a valid, shorter
    video (``interrupted=True``), or, before the first frame, nothing is written
    (``path=None``). Any other error leaves no output file and propagates.
    ``adapters`` (:func:`isoflow.io.attach`) finish the output (the ``--audio`` track is muxed in).
    """
    from .render import render_frames
    sk = runner.sketch
    out = Path(output) if output else default_output(runner)

    result = render_frames(out, runner.next_frame, sk.camera, sk.render, frames=frames,
                           sketch_dir=runner.sketch_path.parent, export_dir=export_dir, stage=sk.stage,
                           progress=progress, fallback=True, surface_dir=surface_dir, subframe=runner.subframe)
    if result.note:
        print(f"note: {result.note}", file=sys.stderr)
    if result.path is None and not result.interrupted:
        raise RenderError(f"{out}: no frame was rendered, nothing written")
    if adapters is not None and result.path is not None:
        adapters.finish(result)
    return result
