"""Keeping clear of a vehicle in the car's path, from the segmentation it already gets.

Why a rule beside the network: the memory policy slows for traffic the way its bags
taught it, but it learned no firm gap. Of the benchmark's vehicle collisions with the
shipped layer (lm10), all four were a car in the ego car's own path: two crossing cars
in held-out weather (tu10 `t1110`, `t1174`) and one in the kinds suite (`t1118`), where
the car slowed to about 2 m/s at the junction and then pulled into it as the other car
crossed, and a queue at a stop sign (operator `t1157`), which the stop-sign rule plans to
stand 2 m short of, the queued car nearer. The segmenter already marks vehicle pixels
(class 5) on every frame, and a flat road makes a pixel's row a distance: the camera's
ground rays (sdv_sim.camera) put each pixel below the horizon on a point of the road in
the car frame. A vehicle pixel's ray meets the vehicle above the road, so its ground
point lies beyond the vehicle (by a third at a bumper 0.3 m up for a camera at 1.25 m):
distances err long and sideways offsets wide, which keeps a car in the next lane out of
the corridor.

The corridor is the car's own path for the next `RANGE_M`: the arc its present steering
drives (bicycle model), `HALF_WIDTH_M` either side of it. The nearest vehicle point in it
on `SEE_FRAMES` frames in a row, with at least `MIN_PIXELS` pixels, caps the speed to what
stops the car `STANDOFF_M` short of it at `DECEL`, as the stop rules do; the runner brakes
with the deceleration needed once that nears the planned one. Nothing is remembered
beyond the frame: a vehicle that drives on lifts the cap as it goes, and the network's
own target pulls the car along behind it.

On a junction's approach (the junction or command head above 0.3) the corridor also
reaches `JUNCTION_LEFT_M` to the left for `JUNCTION_RANGE_M`, the oncoming lane's near
half, and a vehicle there is kept `ONCOMING_EXTRA_M` further off. The three crossing-car
collisions were each an oncoming car turning left across the ego car's path (traced with
`--trace`: its ground point came from 17 m to 3 m ahead at 2.2-3.3 m to the left, then to
under 1.5 m); with the path's corridor alone the car stopped, but inside the junction box,
where the turning car still hit it; kept further off, it stands before the box. Inside a
junction nothing counts (`update`'s `inside`): the towns' cars wait for a car inside one.

Off by default (`vehicle_rule` of the runner and the policy node, `sdv-benchmark
--vehicle-rule`): measured 2026-12-18 on the shipped layer in five variants (docs/policy.md,
"Vehicles in the path"). This one (the band on a junction's approach only, nothing inside
a junction, where the towns' cars wait for the ego car) reaches the goal in 7 of the 8
traced episodes against 4 of 8 off, scores 58 of 60 on the 60-episode set (DS 0.984
against 0.981 off) and on tu10 55 of 60 against 54, but 17 of 20 seen towns against 18
(two timeouts not yet traced).

Pure numpy (no torch, no rclpy).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sdv_control.policy.rules.evidence import Evidence, Verdict, stop_verdict
from sdv_sim.camera import CameraConfig
from sdv_sim.dynamics import VehicleParams

VEHICLE_CLASS = 5  # sdv_perception.classes.CLASS_NAMES
RANGE_M = 20.0  # how far ahead the corridor reaches (ground points, which err long)
HALF_WIDTH_M = 1.3  # either side of the path: half the car's 1.9 m and a margin; the next lane's near edge is 1.75 m off
MIN_PIXELS = 6  # vehicle pixels in the corridor for a frame to count (segmentation speckle stays under it)
SEE_FRAMES = 2  # frames in a row before the rule acts
STANDOFF_M = 4.0  # where the car stops: this far short of the vehicle's nearest ground point
DECEL = 2.5  # m/s^2, planned (the stop rules' deceleration)
JUNCTION_LEFT_M = 3.6  # at a junction the corridor reaches this far left ...
JUNCTION_RANGE_M = 14.0  # ... this far ahead
VEHICLE_INSIDE_P = 0.5  # the in-junction head above this (or the tracker inside): the rule lets go
VEHICLE_JUNCTION_P = 0.3  # the junction or command head above this: the rule's band into the oncoming lane
ONCOMING_EXTRA_M = 4.0  # and a vehicle there is kept this much further off than one in the path


@dataclass
class VehicleAheadRule:
    """Caps the speed for the nearest vehicle in the car's path (module docstring). Built for
    the policy's camera size; the mounting is the simulator's default driver-seat camera."""

    width: int = 200
    height: int = 88
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    armed: bool = False
    distance_m: float = math.inf  # to the nearest vehicle point in the corridor, while armed
    _seen: int = 0

    def __post_init__(self) -> None:
        idx, pts, _ = CameraConfig(width=self.width, height=self.height).ground
        near = (pts[:, 0] > 0.0) & (pts[:, 0] < RANGE_M)
        self._idx, self._x, self._y = idx[near], pts[near, 0], pts[near, 1]

    def reset(self) -> None:
        """A new trip: nothing is ahead yet."""
        self.armed, self.distance_m, self._seen = False, math.inf, 0

    def read(self, seg7: np.ndarray, steer: float, junction: bool = False) -> tuple[float, float]:
        """The nearest vehicle ground points (m ahead, `inf` for none) in the corridor of this
        frame's path and, where `junction` (the car at or in a junction), in the band
        `JUNCTION_LEFT_M` to its left within `JUNCTION_RANGE_M` (the oncoming lane's near
        half); `steer` in [-1, 1], positive to the left (the policy's sign). Each is the
        `MIN_PIXELS`-th nearest pixel's, not one stray pixel's."""
        flat = np.asarray(seg7).reshape(-1)
        if flat.size != self.width * self.height:
            return math.inf, math.inf
        hit = flat[self._idx] == VEHICLE_CLASS
        if int(hit.sum()) < MIN_PIXELS:
            return math.inf, math.inf
        x, y = self._x[hit], self._y[hit]
        kappa = math.tan(float(np.clip(steer, -1.0, 1.0)) * self.vehicle.max_wheel_angle_rad) / self.vehicle.wheelbase
        off = y - 0.5 * kappa * x * x
        inside = np.abs(off) < HALF_WIDTH_M
        path = float(np.sort(x[inside])[MIN_PIXELS - 1]) if int(inside.sum()) >= MIN_PIXELS else math.inf
        left = math.inf
        if junction:
            band = ~inside & (off >= 0.0) & (off < JUNCTION_LEFT_M) & (x < JUNCTION_RANGE_M)
            if int(band.sum()) >= MIN_PIXELS:
                left = float(np.sort(x[band])[MIN_PIXELS - 1])
        return path, left

    def nearest(self, seg7: np.ndarray, steer: float) -> float:
        """The nearest vehicle ground point in the corridor of this frame's path (`read`)."""
        return self.read(seg7, steer)[0]

    def update(self, seg7: np.ndarray, steer: float, speed: float, junction: bool = False, inside: bool = False) -> float:
        """One frame; returns the speed cap (m/s) the vehicle ahead asks for, `inf` for none.
        `junction`: a junction is near, and a vehicle in the band counts too,
        `ONCOMING_EXTRA_M` further off; `inside`: the car is in one, and nothing counts. The
        towns' cars yield to a car inside a junction (sdv_sim.traffic: a connector it
        occupies is one they wait for), so one that stops there for them waits for cars
        waiting for it: the 60-episode set's three deadlocks, and a car stood 20 s for
        that was then driven into."""
        if inside:
            self.reset()
            return math.inf
        path, left = self.read(seg7, steer, junction)
        d = min(path, left - ONCOMING_EXTRA_M)
        self._seen = self._seen + 1 if math.isfinite(d) else 0
        self.armed = self._seen >= SEE_FRAMES
        self.distance_m = d if self.armed else math.inf
        if not self.armed:
            return math.inf
        return math.sqrt(2.0 * DECEL * max(0.0, self.distance_m - STANDOFF_M))

    @property
    def going(self) -> bool:
        """Never: the network's own target pulls the car along behind a vehicle that moves on."""
        return False

    def decel_needed(self, speed: float) -> float:
        """m/s^2 that stop the car `STANDOFF_M` short of the vehicle (0 unless armed)."""
        if not self.armed:
            return 0.0
        room = self.distance_m - STANDOFF_M
        return max(0.0, speed) ** 2 / (2.0 * room) if room > 0.05 else math.inf

    name = "vehicle_ahead"

    def judge(self, ev: Evidence) -> Verdict:
        """One frame: the vehicle pixels of `ev`'s segmentation along the path its steering
        drives; inside a junction, or in its band to the left near one (VEHICLE_INSIDE_P,
        VEHICLE_JUNCTION_P)."""
        inside = ev.inside or ev.junction_p > VEHICLE_INSIDE_P
        junction = max(ev.junction_p, ev.junction_command_p) > VEHICLE_JUNCTION_P
        cap = self.update(ev.seg7, ev.steer, ev.speed, junction, inside)
        return stop_verdict(self, cap, ev.speed, "vehicle")
