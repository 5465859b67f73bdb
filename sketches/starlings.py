"""A murmuration: thousands of starlings wheel over their roost and ripple away from a circling falcon.

Reynolds' boids (:class:`~isoflow.behaviors.Flock`): separation, alignment and
cohesion with a few neighbours each, cruise speed, a weak pull back to the
roost (``roost``: seek the origin; the flock turns in wide arcs instead of
flattening against walls) and a soft box far out as a safety net. The falcon is a point on a slow Lissajous path that the birds flee
(``flee``); the flock parts around it and closes again, the wave of a
murmuration. ``color_by`` colours the birds by speed (``color_slow`` to
``color_fast``) or by heading.
"""
import math

import numpy as np

from isoflow import Param, Sketch, behaviors as b

BOX = (3.0, 1.2, 2.0)   # half extents of the region the falcon circles in


class Starlings(Sketch):
    """A murmuration: thousands of starlings wheel over their roost and ripple away from a circling falcon."""

    count = Param(10000, min=1, max=200_000, doc="number of starlings")
    separation = Param(2.5, min=0.0, max=100.0, doc="weight of keeping distance from close neighbours")
    alignment = Param(1.2, min=0.0, max=100.0, doc="weight of matching the neighbours' heading")
    cohesion = Param(1.0, min=0.0, max=100.0, doc="weight of steering to the neighbours' centre")
    roost = Param(0.25, min=0.0, max=10.0, doc="weight of the pull back to the roost (the origin)")
    speed = Param(1.0, min=0.01, max=100.0, doc="top speed (units/s); birds cruise at 80% of it")
    falcon = Param(6.0, min=0.0, max=100.0, doc="how hard the birds flee the falcon (0: no falcon)")
    falcon_radius = Param(0.6, min=0.0, max=10.0, doc="birds closer than this to the falcon flee")
    falcon_speed = Param(1.0, min=0.0, max=20.0, doc="how fast the falcon circles (loops per 10 s)")
    color_by = Param("speed", choices=("speed", "heading"), doc="colour birds by speed or by heading")
    color_slow = Param((0.02, 0.02, 0.04), min=0.0, max=1.0, doc="colour of slow birds (color_by = speed)")
    color_fast = Param((0.25, 0.2, 0.3), min=0.0, max=1.0, doc="colour of fast birds (color_by = speed)")
    falcon_color = Param((0.05, 0.0, 0.0), min=0.0, max=1.0, doc="colour of the falcon")
    bird_size = Param(0.014, min=0.001, max=1.0, doc="drawn radius of a bird")

    defaults = {"render.shader": "constant", "render.background": (0.78, 0.52, 0.42), "render.ambient": 0.7,
                "render.specular": 0.0, "camera.position": (0.0, 0.4, 7.5), "camera.target": (0.0, 0.0, 0.0),
                "camera.fov": 45.0, "render.trails": 0.8}

    def setup(self):
        rng = np.random.default_rng(self.seed)
        n = int(self.count)
        self.birds = self.swarm("birds", n, size=float(self.bird_size))
        pos = rng.normal(0.0, 1.0, (n, 3)) * (0.9, 0.35, 0.6)
        vel = (0.8 * float(self.speed), 0.0, 0.0) + rng.normal(0.0, 0.2, (n, 3))
        self.birds.add_points(pos, vel, color=self.colors(vel))
        big = tuple(2.0 * c for c in BOX)    # a soft box far out: a safety net, the roost does the work
        self.flock = b.Flock(separation=self.separation, alignment=self.alignment, cohesion=self.cohesion,
                             max_speed=self.speed, cruise_speed=0.8 * float(self.speed),
                             min_speed=0.4 * float(self.speed), seek=self.roost, seek_target=(0.0, 0.0, 0.0),
                             flee=self.falcon, flee_radius=self.falcon_radius,
                             world="box", bounds_lo=tuple(-c for c in big), bounds_hi=big, margin=1.0,
                             color_by=self.color_by, color_slow=self.color_slow, color_fast=self.color_fast)
        self.birds.behave(self.flock)
        self.hawk = self.swarm("falcon", 1, space=None, static=True, size=0.05)
        self.hawk.add_points([self.falcon_at(0.0)])

    def colors(self, vel):
        """The colours the flock gives birds of velocities ``vel`` (for the first frame)."""
        sp = np.linalg.norm(vel, axis=1, keepdims=True)
        if self.color_by == "heading":
            return 0.5 + 0.5 * vel / sp
        t = np.clip(sp / float(self.speed), 0.0, 1.0)
        return np.asarray(self.color_slow) + (np.asarray(self.color_fast) - np.asarray(self.color_slow)) * t

    def falcon_at(self, t):
        """The falcon's path: a slow Lissajous loop through the box."""
        w = 2.0 * math.pi * float(self.falcon_speed) / 10.0
        return (0.8 * BOX[0] * math.sin(w * t), 0.6 * BOX[1] * math.sin(1.7 * w * t + 0.5),
                0.6 * BOX[2] * math.cos(1.3 * w * t))

    def draw(self, frame):
        self.flock.flee_target = self.falcon_at(self.time)
        self.hawk.set("pos", self.flock.flee_target)
        self.particles(self.birds)
        if self.falcon > 0:
            self.particles(self.hawk, color=self.falcon_color)
