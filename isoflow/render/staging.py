"""Files of one render written aside and swapped in together (PNG frames, PLY exports).

A :class:`StagedFolder` writes into a hidden folder inside the destination folder
(``.isoflow-partial-<random>/``, so the final rename stays on one file system). Only
:meth:`~StagedFolder.commit` moves the files into place, and then removes the files of
an earlier render that this one did not write again (the names the ``owned`` pattern
matches: ``frame_00000.png`` ..., never anything else in the folder), so the folder
holds exactly the new sequence. :meth:`~StagedFolder.abort` deletes the hidden folder:
an earlier render's files stay as they were.
"""
from __future__ import annotations

import os
import re
import shutil
import tempfile
from pathlib import Path

from ..errors import RenderError


def _reason(e: OSError) -> str:
    return e.strerror or str(e)


class StagedFolder:
    """Files written into a hidden folder of ``folder``, moved into place by :meth:`commit`.

    Args:
        folder: the destination (created if needed; an existing file there is an error).
        owned: names in ``folder`` that belong to this kind of output (stale ones are removed
            on commit).
        what: how errors name the output (``"PNG frames"``).
    """

    def __init__(self, folder, owned: re.Pattern, what: str = "files"):
        self.folder = Path(folder)
        self.owned = owned
        self.what = what
        if self.folder.exists() and not self.folder.is_dir():
            raise RenderError(f"{self.folder}: exists and is not a folder (for {what})")
        bad = next((p for p in self.folder.parents if p.exists() and not p.is_dir()), None)
        if bad is not None:
            raise RenderError(f"{self.folder}: {bad} is a file, not a folder")
        self.created = not self.folder.exists()
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            self.tmp = Path(tempfile.mkdtemp(prefix=".isoflow-partial-", dir=self.folder))
        except OSError as e:
            raise RenderError(f"cannot create the folder {self.folder}: {_reason(e)}") from None
        self.names: list[str] = []
        self.removed: list[Path] = []   # stale files of an earlier render, removed by commit()
        self.done = False

    def path(self, name: str) -> Path:
        """Where to write the file ``name`` now (inside the hidden folder)."""
        if name not in self.names:
            self.names.append(name)
        return self.tmp / name

    def final(self, name: str) -> Path:
        return self.folder / name

    def commit(self) -> list[Path]:
        """Move the files into place; remove the stale ones; returns the final paths."""
        if self.done:
            return [self.final(n) for n in self.names]
        self.done = True
        written = set(self.names)
        out = []
        try:
            for n in self.names:
                if (self.tmp / n).exists():
                    os.replace(self.tmp / n, self.final(n))
                    out.append(self.final(n))
            for f in sorted(self.folder.iterdir()):
                if f.name not in written and self.owned.fullmatch(f.name) and f.is_file():
                    f.unlink()
                    self.removed.append(f)
        except OSError as e:
            raise RenderError(f"cannot move the {self.what} into {self.folder}: {_reason(e)}") from None
        finally:
            shutil.rmtree(self.tmp, ignore_errors=True)
        return out

    def abort(self) -> None:
        """Delete what was written; the folder's earlier files stay untouched."""
        self.done = True
        shutil.rmtree(self.tmp, ignore_errors=True)
        try:   # a folder this render created, left empty
            if self.created and not any(self.folder.iterdir()):
                self.folder.rmdir()
        except OSError:
            pass


def pattern_regex(pattern: str) -> re.Pattern:
    """``frame_%05d.png`` -> a regex matching ``frame_00000.png``, ``frame_123456.png``."""
    m = re.search(r"%0?\d*d", pattern)
    if m is None:
        return re.compile(re.escape(pattern))
    return re.compile(re.escape(pattern[:m.start()]) + r"-?\d+" + re.escape(pattern[m.end():]))
