"""Writes bass_pulse.wav: 4 s of kick drums at 120 bpm with off-beat hats (16 kHz, mono, 16 bit).

    python assets/audio/make_bass_pulse.py [OUT.wav]
"""
import sys
import wave
from pathlib import Path

import numpy as np

SR = 16_000


def bass_pulse(seconds: float = 4.0, bpm: float = 120.0, sr: int = SR) -> np.ndarray:
    t = np.arange(int(seconds * sr)) / sr
    beat = 60.0 / bpm
    x = np.zeros_like(t)
    rng = np.random.default_rng(0)
    for k in range(int(seconds / beat)):
        u = t - k * beat
        on = u >= 0
        # kick: a sine falling from 110 to 45 Hz, decaying in ~0.15 s
        f = 45.0 + 65.0 * np.exp(-u[on] / 0.03)
        phase = 2 * np.pi * np.cumsum(f) / sr
        x[on] += 0.8 * np.sin(phase) * np.exp(-u[on] / 0.15)
        # hat half a beat later: high-passed noise, 30 ms
        v = u - 0.5 * beat
        hat = (v >= 0) & (v < 0.05)
        noise = rng.normal(0.0, 1.0, hat.sum())
        x[hat] += 0.15 * np.diff(noise, prepend=0.0) * np.exp(-v[hat] / 0.01)
    return np.clip(x, -1.0, 1.0)


def write(path, x, sr: int = SR) -> None:
    with wave.open(str(path), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(sr)
        w.writeframes((x * 32767).astype("<i2").tobytes())


if __name__ == "__main__":
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).with_name("bass_pulse.wav")
    write(out, bass_pulse())
    print(f"wrote {out}")
