"""Agents that sing: a flock whose spread, speed and height go out as OSC for a synth to play.

A flock of ``count`` birds (:class:`~isoflow.behaviors.Flock`) wheels around a
roost. Every frame isoflow sends the flock's figures as one OSC bundle
(``presets/singing_flock.toml``: ``[osc.out]`` to SuperCollider on
127.0.0.1:57120): ``/isoflow/flock/count``, ``centroid``, ``spread``, ``mean_speed``,
``max_speed``. The sketch adds voices of its own with ``self.osc.send``: the birds
are split into ``voices`` groups from left to right (by x), and ``/isoflow/flock/voice
i height speed`` carries each group's mean height (-1..1 for -1.5..1.5 units) and
mean speed.
``assets/supercollider/singing_flock.scd`` plays them: each voice a sine whose
pitch follows its height on a pentatonic scale and whose loudness follows its
speed, over a noise drone filtered by the flock's spread.

    isoflow run singing_flock --preset singing_flock         # live, sending to 127.0.0.1:57120
    isoflow render --preset singing_flock --osc-out 127.0.0.1:57120   # offline, timetags = video time
"""
import numpy as np

from isoflow import Param, Sketch, behaviors as b


class SingingFlock(Sketch):
    """Agents that sing: a flock whose spread, speed and height go out as OSC for a synth to play."""

    count = Param(1500, min=4, max=100_000, doc="number of birds")
    voices = Param(4, min=1, max=16, doc="groups of birds (left to right) sent as /isoflow/flock/voice i height speed")
    speed = Param(1.2, min=0.05, max=20.0, doc="top speed (units/s)")
    cohesion = Param(1.0, min=0.0, max=100.0, doc="weight of steering to the neighbours' centre")
    separation = Param(2.0, min=0.0, max=100.0, doc="weight of keeping distance from close neighbours")
    roost = Param(0.4, min=0.0, max=10.0, doc="pull back to the roost at the origin")
    wander = Param(0.6, min=0.0, max=10.0, doc="each bird's own random wandering")

    defaults = {"render.shader": "velocity", "shader.max_speed": 1.5, "render.background": (0.05, 0.05, 0.09),
                "camera.position": (0.0, 0.6, 6.0), "camera.target": (0.0, 0.0, 0.0), "camera.fov": 45.0,
                "render.seconds": 12.0}

    def setup(self):
        rng = np.random.default_rng(self.seed)
        n = int(self.count)
        self.flock_swarm = self.swarm("flock", n, size=0.025)
        pos = rng.normal(0.0, 0.8, (n, 3)) * (1.0, 0.5, 0.7)
        vel = (0.8 * float(self.speed), 0.0, 0.0) + rng.normal(0.0, 0.3, (n, 3))
        self.flock_swarm.add_points(pos, vel)
        self.flock = b.Flock(separation=self.separation, cohesion=self.cohesion, max_speed=self.speed,
                             cruise_speed=0.8 * float(self.speed), min_speed=0.3 * float(self.speed),
                             separation_radius=0.15, alignment_radius=0.3, cohesion_radius=0.4,
                             seek=self.roost, seek_target=(0.0, 0.0, 0.0), wander=self.wander,
                             world="box", bounds_lo=(-4.0, -2.5, -3.0), bounds_hi=(4.0, 2.5, 3.0), margin=0.8)
        self.flock_swarm.behave(self.flock)

    def voice_figures(self):
        """Per voice (the birds in equal groups from left to right): (mean height in -1..1, mean speed)."""
        st = self.flock_swarm.state(["pos", "vel"])
        order = np.argsort(st["pos"][:, 0], kind="stable")
        speed = np.linalg.norm(st["vel"], axis=1)
        out = []
        for g in np.array_split(order, int(self.voices)):
            if len(g) == 0:
                out.append((0.0, 0.0))
                continue
            out.append((float(np.clip(st["pos"][g, 1].mean() / 1.5, -1.0, 1.0)), float(speed[g].mean())))
        return out

    def draw(self, frame):
        for i, (height, speed) in enumerate(self.voice_figures()):
            self.osc.send("/isoflow/flock/voice", i, height, speed)
        self.particles(self.flock_swarm)
