"""Memory estimates made before allocating: a swarm's arrays, a renderer's frame buffers.

Taichi allocates what it is asked for and fails late (or wraps a byte count past 2^31
around); these estimates let isoflow refuse, in one line naming the key and what
would fit, what this machine cannot hold, before anything is allocated.
"""
from __future__ import annotations

import os

from .errors import IsoflowError

INT32_MAX = 2 ** 31 - 1
#: the share of the available memory one request may take
SHARE = 0.8
#: bytes per pixel of the frame buffers: raster (image f32x3, u8 copy, depth u64, 5 f32 sums),
#: ggui and ggui-scene add GGUI's canvas and the float and byte read-back copies
BYTES_PER_PIXEL = {"raster": 46, "ggui": 80, "ggui-scene": 80}


class OutOfMemory(IsoflowError):
    """A request this machine cannot hold (a subclass of :class:`IsoflowError`)."""


def available_bytes() -> int | None:
    """The memory available to this process now (``MemAvailable``, also a cgroup's limit
    where lower); None where it cannot be read."""
    avail = None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    avail = int(line.split()[1]) * 1024
                    break
    except (OSError, ValueError):
        pass
    if avail is None:
        try:
            avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (ValueError, OSError, AttributeError):
            return None
    for p in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            text = open(p).read().strip()
        except OSError:
            continue
        if text.isdigit():
            avail = min(avail, int(text))
    return avail


def fmt_bytes(n: float) -> str:
    """``1.5 GB`` (decimal units, no wrap-around: Python integers)."""
    n = float(n)
    for unit in ("B", "kB", "MB", "GB", "TB", "PB"):
        if abs(n) < 1000.0 or unit == "PB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000.0
    return f"{n:.1f} PB"


def check(what: str, need: int, fix: str, available: int | None = None) -> None:
    """Raise :class:`OutOfMemory` when ``need`` bytes exceed :data:`SHARE` of the memory
    available (``available``, default :func:`available_bytes`)."""
    avail = available_bytes() if available is None else available
    if avail is None or need <= SHARE * avail:
        return
    raise OutOfMemory(f"{what} needs about {fmt_bytes(need)} of memory, more than this machine can give "
                       f"({fmt_bytes(avail)} available); {fix}")


def swarm_bytes(capacity: int, rows: dict) -> int:
    """A swarm's arrays: f3 (12 B), f1 and i1 (4 B) rows, twice (the sort's second buffers),
    and its space's cell and rank per agent (8 B). Behaviors' own per-agent arrays (the
    fluid's neighbour lists) are not counted."""
    return int(capacity) * (2 * (12 * rows["f3"] + 4 * rows["f1"] + 4 * rows["i1"]) + 8)


def check_swarm(name: str, capacity: int, rows: dict) -> None:
    cap = int(capacity)
    biggest = max(rows["f3"] * 3, rows["f1"], rows["i1"]) * cap
    if biggest > INT32_MAX:
        raise OutOfMemory(f"swarm {name!r}: capacity = {cap:,} is too large: its arrays would hold "
                           f"{biggest:,} numbers, more than Taichi's limit {INT32_MAX:,}; give a capacity "
                           f"below {INT32_MAX // max(rows['f3'] * 3, rows['f1'], rows['i1']):,}")
    need = swarm_bytes(cap, rows)
    per = swarm_bytes(1, rows)
    avail = available_bytes()
    fit = f"; at most about {int(SHARE * avail / per):,} agents fit" if avail else ""
    check(f"swarm {name!r} with capacity = {cap:,}", need, f"lower its capacity{fit}")


def check_frame(width: int, height: int, backend: str,
                fix: str = "render smaller (e.g. --size 3840x2160) or with --backend raster") -> None:
    need = int(width) * int(height) * BYTES_PER_PIXEL.get(backend, 80)
    check(f"a {int(width)}x{int(height)} frame (render.width, render.height; backend {backend})", need, fix)
