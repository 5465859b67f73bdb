"""``isoflow bench --only osc``: the cost of OSC out per frame and the latency of OSC in."""
from __future__ import annotations

import socket
import threading
import time
from types import SimpleNamespace

import numpy as np


def _runner(n: int):
    from ..sketch import Sketch
    sk = Sketch()
    s = sk.swarm("agents", n, space=None)
    rng = np.random.default_rng(0)
    s.add_points(rng.uniform(-1, 1, (n, 3)), rng.normal(0, 1, (n, 3)))
    return SimpleNamespace(sketch=sk, live={})


def osc_bench(n: int = 100_000, frames: int = 200) -> dict:
    """Milliseconds per frame of :meth:`OscOut.frame` (figures, bundle, send to 127.0.0.1) for ``n``
    agents with the default figures; frames from an OSC message sent to its value applied."""
    from .figures import default_figures
    from .osc import OscIn, OscOut
    run = _runner(n)
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.2)
    got = []
    stop = threading.Event()

    def drain():
        while not stop.is_set():
            try:
                got.append(len(rx.recv(65536)))
            except socket.timeout:
                pass

    th = threading.Thread(target=drain, daemon=True)
    th.start()
    out = OscOut("127.0.0.1", rx.getsockname()[1])
    try:
        for k in range(5):                      # compile, warm up
            out.poll(run)
            out.frame(run, k)
        ms = []
        for k in range(frames):
            t = time.perf_counter()
            out.poll(run)
            out.frame(run, k)
            ms.append(1e3 * (time.perf_counter() - t))
    finally:
        time.sleep(0.3)
        stop.set()
        th.join()
        rx.close()
        out.close()
    # OSC in: a message sent now must be applied at the next frame (polled one frame period later)
    from pythonosc.udp_client import SimpleUDPClient
    inp = OscIn(0, "127.0.0.1")
    try:
        SimpleUDPClient("127.0.0.1", inp.port).send_message("/isoflow/param/sim.speed", 0.5)
        k = 0
        while k < 30:
            time.sleep(1 / 30)
            k += 1
            inp.poll(run)
            if run.sketch.stage.sim.speed == 0.5:
                break
    finally:
        inp.close()
    return {"agents": n, "figures": list(default_figures(run.sketch.stage.swarms["agents"])),
            "frames": frames, "ms_median": float(np.median(ms)), "ms_max": float(np.max(ms)),
            "bundle_bytes": int(np.median(got)) if got else 0, "bundles_received": len(got),
            "in_frames": k}
