"""Frame output: H.264 MP4 through imageio-ffmpeg, or a PNG sequence.

:func:`open_output` picks the writer from the path:

* ``*.mp4``, ``*.m4v``, ``*.mov``: :class:`VideoWriter`, H.264 (libx264) in
  ``yuv420p`` with ``+faststart``, which plays in browsers and QuickTime. yuv420p
  needs an even width and height; odd sizes raise :class:`RenderError` up front.
  ``*.webm``: VP9 (libvpx-vp9), yuv420p too; ``*.gif``: an animated GIF, any size.
* a folder (an existing directory, a path ending in ``/``, or a path without a
  suffix): PNG files ``frame_00000.png``, ``frame_00001.png``, ... inside it;
* a pattern such as ``out/frame_%04d.png``: PNG files numbered by the pattern.

Nothing half-written is left behind. The video goes to a hidden temporary file
in the destination folder (``.<name>.<random>.partial.mp4``) that is moved into
place only by a successful :meth:`VideoWriter.close`; :meth:`~VideoWriter.abort`
deletes it. PNG frames go to a hidden folder inside the destination folder and
are moved into place together when the render ends (:mod:`.staging`); frames of an
earlier render there that this one did not write again are removed then, and a
failed render leaves the earlier frames untouched.

Ctrl-C: imageio-ffmpeg starts ffmpeg in its own process group, so the
interrupt reaches Python only; :meth:`VideoWriter.write` holds the interrupt back
until the frame is fully handed to ffmpeg (a half-sent frame would kill the
encoder), then raises it. The caller then calls :meth:`~VideoWriter.close` and
gets a valid, shorter video (``with open_output(...) as w`` does that: on
KeyboardInterrupt it closes, on any other error it aborts). A second Ctrl-C
while closing gives up and removes the temporary file.
"""
from __future__ import annotations

import os
import re
import signal
import tempfile
import threading
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from ..errors import RenderError
from .settings import check_even
from .staging import StagedFolder, pattern_regex

VIDEO_EXTS = (".mp4", ".m4v", ".mov", ".webm", ".gif")
#: formats without yuv420p's even-size rule
ANY_SIZE_EXTS = (".gif",)
IMAGE_EXTS = (".png",)
_PATTERN = re.compile(r"%0?\d*d")


@contextmanager
def _hold_sigint():
    """Defer SIGINT (and SIGTERM, SIGHUP where a Python handler is set for them, as
    ``isoflow render`` does) until the block ends, main thread only; a second signal
    interrupts at once. At the end the held signal's own handler runs (and raises)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got = []
    sigs = [signal.SIGINT] + [getattr(signal, n) for n in ("SIGTERM", "SIGHUP") if hasattr(signal, n)]
    olds = {}

    def handler(signum, frame):
        got.append(signum)
        for sg, h in olds.items():
            signal.signal(sg, h)

    try:
        for sg in sigs:
            h = signal.getsignal(sg)
            if sg == signal.SIGINT and not callable(h):
                h = signal.default_int_handler
            elif not callable(h):
                continue
            olds[sg] = signal.getsignal(sg)
            signal.signal(sg, handler)
    except (ValueError, TypeError):  # not allowed here: run unprotected
        for sg, h in olds.items():
            signal.signal(sg, h)
        yield
        return
    try:
        yield
    finally:
        for sg, h in olds.items():
            signal.signal(sg, h)
    if got:
        h = olds.get(got[0])
        if callable(h) and h is not signal.default_int_handler:
            h(got[0], None)
        raise KeyboardInterrupt


def _os_reason(e: OSError) -> str:
    """An OSError's reason alone (``No space left on device``), without the errno prefix."""
    return e.strerror or str(e)


def _check_frame(frame: np.ndarray, width: int, height: int) -> np.ndarray:
    a = np.asarray(frame)
    if a.shape != (height, width, 3):
        raise RenderError(f"frame has shape {a.shape}; this output expects ({height}, {width}, 3) "
                          f"(rows top-first, RGB)")
    if a.dtype != np.uint8:
        raise RenderError(f"frame dtype is {a.dtype}; expected uint8")
    return np.ascontiguousarray(a)


class VideoWriter:
    """Video writer through imageio-ffmpeg. ``write(frame)`` takes ``uint8 (height, width, 3)``
    rows top-first. The extension picks the format: ``.mp4``/``.m4v``/``.mov`` H.264 (yuv420p),
    ``.webm`` VP9 (yuv420p, constant quality), ``.gif`` an animated GIF with one palette made
    from all frames (ffmpeg's palettegen/paletteuse; any size).

    Args:
        path: destination; its folder is created if needed.
        crf: constant rate factor (H.264: 0 lossless .. 51 worst, 18 looks lossless; VP9 gets
            ``crf + 13``, its scale's equivalent; unused by GIF).
        preset: x264 speed preset (H.264 only).
    """

    def __init__(self, path, width: int, height: int, fps: float = 30, *, crf: int = 18,
                 preset: str = "medium"):
        import imageio_ffmpeg
        self.path = Path(path)
        if self.path.suffix.lower() not in VIDEO_EXTS:
            raise RenderError(f"{self.path}: a video needs one of the extensions {', '.join(VIDEO_EXTS)}")
        self.width, self.height, self.fps = int(width), int(height), fps
        ext = self.path.suffix.lower()
        if ext not in ANY_SIZE_EXTS:
            check_even(self.width, self.height)
        if not 0 <= int(crf) <= 51:
            raise RenderError(f"render.crf = {crf}: must be in [0, 51]")
        bad = next((p for p in self.path.parents if p.exists() and not p.is_dir()), None)
        if bad is not None:
            raise RenderError(f"cannot write the video {self.path}: {bad} is a file, not a folder")
        if self.path.is_dir():
            raise RenderError(f"cannot write the video {self.path}: it is a folder")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{self.path.stem}.", suffix=".partial" + self.path.suffix,
                                       dir=self.path.parent)
            os.close(fd)
        except OSError as e:
            raise RenderError(f"cannot write the video {self.path}: {_os_reason(e)}") from None
        self.tmp_path = Path(tmp)
        self.frames = 0
        self.closed = False
        codec, pix = "libx264", "yuv420p"
        if ext == ".webm":
            codec = "libvpx-vp9"
            out = ["-crf", str(min(63, int(crf) + 13)), "-b:v", "0", "-row-mt", "1", "-f", "webm"]
        elif ext == ".gif":
            codec, pix = "gif", "pal8"
            out = ["-filter_complex", "split[a][b];[a]palettegen=stats_mode=diff[p];[b][p]paletteuse",
                   "-f", "gif"]
        else:
            out = ["-preset", str(preset), "-crf", str(int(crf)), "-movflags", "+faststart",
                   "-f", "mov" if ext == ".mov" else "mp4"]
        self._gen = imageio_ffmpeg.write_frames(str(self.tmp_path), (self.width, self.height), fps=fps,
                                                codec=codec, pix_fmt_in="rgb24", pix_fmt_out=pix,
                                                quality=None, macro_block_size=1, ffmpeg_log_level="error",
                                                output_params=out)
        try:
            with _hold_sigint():
                self._gen.send(None)  # starts ffmpeg
        except BaseException:
            self._discard()
            raise

    def write(self, frame: np.ndarray) -> None:
        """Append one frame (uint8 (H, W, 3), rows top-first)."""
        if self.closed:
            raise RenderError(f"{self.path}: write() after close()/abort()")
        a = _check_frame(frame, self.width, self.height)
        with _hold_sigint():  # a Ctrl-C during the send is raised after it, the frame counted
            try:
                self._gen.send(a)
            except (OSError, StopIteration) as e:
                self.abort()
                raise RenderError(self._failure("stopped while writing", e)) from None
            self.frames += 1

    def close(self) -> Path:
        """Finish the video and move it into place; returns its path. Closing twice is a no-op."""
        if self.closed:
            return self.path
        if self.frames == 0:
            self.abort()
            raise RenderError(f"{self.path}: no frames were written; nothing saved")
        try:
            with _hold_sigint():
                self._gen.close()
        except KeyboardInterrupt:
            self._discard()
            raise
        except Exception as e:
            self._discard()
            raise RenderError(self._failure("failed to finish", e)) from None
        self.closed = True
        if not self.tmp_path.exists() or self.tmp_path.stat().st_size == 0:
            self._discard()
            raise RenderError(f"ffmpeg wrote nothing for {self.path}")
        if self._disk_low():
            # ffmpeg may end without an error when the disk fills while it finishes the file
            # ("Error closing file: No space left on device"): count what it wrote
            import imageio_ffmpeg
            try:
                got = imageio_ffmpeg.count_frames_and_secs(str(self.tmp_path))[0]
            except Exception:
                got = -1
            if got != self.frames:
                self._discard()
                raise RenderError(f"ffmpeg failed to finish {self.path}: no space left on device")
        try:  # mkstemp made it private (0600); give it the permissions a normal file gets
            um = os.umask(0)
            os.umask(um)
            os.chmod(self.tmp_path, 0o666 & ~um)
        except OSError:
            pass
        os.replace(self.tmp_path, self.path)
        return self.path

    def _disk_low(self) -> bool:
        """Less room left beside the video than one more uncompressed frame, or 1 MB."""
        import shutil
        try:
            return shutil.disk_usage(self.path.parent).free < max(1 << 20, 4 * self.width * self.height)
        except OSError:
            return False

    def _failure(self, doing: str, e: BaseException) -> str:
        """The message for ffmpeg's failure: a full disk says so (ffmpeg's own exit shows
        here only as a broken pipe), else ffmpeg's message on one line."""
        import errno
        if isinstance(e, OSError) and e.errno == errno.ENOSPC or self._disk_low():
            return f"ffmpeg {doing} {self.path}: no space left on device"
        text = " ".join(str(e).split())
        return f"ffmpeg {doing} {self.path}: {text[:300]}"

    def _discard(self) -> None:
        self.closed = True
        try:
            self.tmp_path.unlink()
        except FileNotFoundError:
            pass

    def abort(self) -> None:
        """Stop ffmpeg and delete the temporary file; the destination is left untouched."""
        if self.closed:
            return
        try:
            self._gen.throw(SystemExit)  # imageio-ffmpeg kills ffmpeg on a BaseException
        except BaseException:
            pass
        self._discard()

    def __enter__(self):
        return self

    def __exit__(self, et, ev, tb):
        if et is None or issubclass(et, KeyboardInterrupt):
            if not self.closed and self.frames:
                self.close()
            else:
                self.abort()
        else:
            self.abort()
        return False

    def __del__(self):
        try:
            if not self.closed:
                self.abort()
        except Exception:
            pass


class PngSequenceWriter:
    """PNG files: ``folder/frame_00000.png ...`` or numbered by a ``%d`` pattern."""

    def __init__(self, target, width: int, height: int, *, start: int = 0):
        target = str(target)
        if _PATTERN.search(Path(target).name):
            self.pattern = target
        else:
            self.pattern = str(Path(target) / "frame_%05d.png")
        try:
            self.pattern % 0
        except (TypeError, ValueError):
            raise RenderError(f"{target}: a PNG pattern needs exactly one %d field (frame_%04d.png)") from None
        self.folder = Path(self.pattern % 0).parent
        name = Path(self.pattern).name
        self.stage = StagedFolder(self.folder, pattern_regex(name), "PNG frames")
        self.name_pattern = name
        self.width, self.height = int(width), int(height)
        self.index = int(start)
        self.frames = 0
        self.written: list[Path] = []
        self.closed = False
        self.path = Path(self.pattern)

    def write(self, frame: np.ndarray) -> None:
        import imageio.v3 as iio
        if self.closed:
            raise RenderError(f"{self.pattern}: write() after close()/abort()")
        a = _check_frame(frame, self.width, self.height)
        name = self.name_pattern % self.index
        data = iio.imwrite("<bytes>", a, extension=".png")   # encoded here, written by us: a failed
        try:                                                  # write leaves no half-closed imageio file
            with _hold_sigint():
                with open(self.stage.path(name), "wb") as fh:
                    fh.write(data)
        except OSError as e:
            raise RenderError(f"cannot write {self.stage.final(name)}: {_os_reason(e)}") from None
        self.index += 1
        self.frames += 1

    def close(self) -> Path:
        """Move the frames into the folder together; the frames of an earlier render there
        that this one did not write again are removed (:class:`StagedFolder`)."""
        if not self.closed:
            self.closed = True
            self.written = self.stage.commit()
        return self.folder

    def abort(self) -> None:
        """Delete the frames this writer wrote; an earlier render's frames stay untouched."""
        self.closed = True
        self.stage.abort()

    def __enter__(self):
        return self

    def __exit__(self, et, ev, tb):
        if et is None or issubclass(et, KeyboardInterrupt):
            self.close()
        else:
            self.abort()
        return False


def output_kind(path) -> str:
    """``"video"`` or ``"png"`` for an output path; :class:`RenderError` for anything else."""
    p = str(path)
    suffix = Path(p).suffix.lower()
    if _PATTERN.search(Path(p).name):
        if suffix in IMAGE_EXTS:
            return "png"
        raise RenderError(f"{p}: numbered frames must be PNG (e.g. out/frame_%04d.png)")
    if p.endswith(("/", os.sep)) or Path(p).is_dir() or suffix == "":
        return "png"
    if suffix in VIDEO_EXTS:
        return "video"
    if suffix in IMAGE_EXTS:
        raise RenderError(f"{p}: for PNG frames give a folder (out/) or a numbered pattern (out/frame_%04d.png)")
    raise RenderError(f"{p}: unknown output type {suffix!r}; use a video ({', '.join(VIDEO_EXTS)}), "
                      f"a folder for PNG frames (out/), or a pattern like out/frame_%04d.png")


def open_output(path, width: int, height: int, fps: float = 30, *, crf: int = 18, preset: str = "medium"):
    """The writer for ``path`` (see the module docstring). Use as a context manager or call
    ``write(frame)`` then ``close()`` (or ``abort()``)."""
    if output_kind(path) == "video":
        return VideoWriter(path, width, height, fps, crf=crf, preset=preset)
    return PngSequenceWriter(path, width, height)
