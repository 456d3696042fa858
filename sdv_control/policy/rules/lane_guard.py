"""Keeping a turn's exit inside its lane, from the segmentation the policy already gets.

Why a rule beside the network: the turn branches end their turns wide. Every unsafe
ending of the wrong suite with the shipped layer (lm10) but one was a lane line touched
on the way out of a turn: three left turns (two at a town's corner, one at a junction)
whose right corner crossed the exit road's edge line at 160-175 degrees of heading, and a
right turn through a corner that crossed the centre line (traced with `--trace`, which
shows the steer: the branch's steering eases off 10-20 degrees before the car is square
with the exit road, or, at the right-hand corner, began late on LANE_FOLLOW and ran out of
lock). In the other suites each such touch costs 5% of the driving score.

The exit road's lines are in the frame while this happens: the segmenter marks lane
markings (class 2: edge lines, the dashed centre line, stop lines) and sidewalk (class 3),
and on a flat road each pixel below the horizon is a point on the ground in the car frame
(sdv_sim.camera's ground rays). The exit road runs square to the heading the turn began
on (the towns' roads meet at right angles, as the bend rule also takes), so each of its
lines has one offset across it. The guard takes the boundary points outward of the car
across the exit road (a left turn's outside is the road's right edge, lane marking or
sidewalk; a right turn's the centre line, lane marking only: the oncoming lane is road)
and their `MIN_PIXELS`-th nearest offset as the outside line. Driving on at the present
steering's radius R the car comes square with the exit road R (1 - cos phi) further out,
phi the turn still to go; where that leaves less than `MARGIN_M` between the car's side
and the line, the guard steers into the turn by the curvature that leaves `MARGIN_M`, at
most `MAX_EXTRA_STEER` more, never less than the network asked. Centred in its lane the
car's side is 0.43 m from the edge line's paint and 0.80 m from the centre line's.

A first version measured the clearance against the arc the steering drives, on the
outside of that arc: the exit road's centre line, crossed by an arc still curving into a
left turn, then counted as outside, and the guard turned two cars past square and over it
(wrong `t1176`, operator `t1193`).

It acts only where a turn ends: from `FROM_DEG` of the turn on (the runner's turn branch,
and the car turned that far from its last steady heading) up to `UNTIL_DEG`, and for
`AFTER_FRAMES` frames after the branch is left, so a lane's ordinary driving, a
junction's approach and the first half of a turn are the network's alone, and a car
already square with the exit road is never turned past it.

On by default (`lane_guard` of the runner and the policy node, `sdv-benchmark
--no-lane-guard` to drive without it): measured 2026-12-18 on the shipped layer, the wrong
suite 31 of 32 safe against 27, no episode lost in the 60-episode set, tu10, kinds or
operator suites, driving scores up or equal (docs/experiments/ (the policy's logs), "Turn exits").

Pure numpy (no torch, no rclpy).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sdv_control.policy.rules.evidence import Evidence, Verdict
from sdv_sim.camera import CameraConfig
from sdv_sim.dynamics import VehicleParams

LANE_MARKING_CLASS, SIDEWALK_CLASS = 2, 3  # sdv_perception.classes.CLASS_NAMES
NEAR_M, RANGE_M = 1.5, 8.0  # the stretch of the predicted path looked at (ground points ahead of the car's centre)
MIN_PIXELS = 6  # the clearance is the MIN_PIXELS-th smallest (segmentation speckle stays under it)
MARGIN_M = 0.3  # clearance kept between the car's side and the boundary
MAX_EXTRA_STEER = 0.35  # the most steering added on a frame
FROM_DEG = 40.0  # the guard acts once the car has turned this far ...
AFTER_FRAMES = 10  # ... and for this many frames after the turn branch is left,
CLEARANCE_FLOOR_M = 5.0  # a clearance reported as at most this far over the line
UNTIL_DEG = 88.0  # but adds nothing once the car has turned this far (square with the exit road)


@dataclass
class LaneExitGuard:
    """Adds steering into a turn whose exit would cross the outside line (module
    docstring). Built for the policy's camera size; the mounting is the simulator's
    default driver-seat camera."""

    width: int = 200
    height: int = 88
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    side: str | None = None  # LEFT or RIGHT: the turn being guarded
    clearance_m: float = math.inf  # on the latest guarded frame
    added: float = 0.0  # steering added on the latest frame
    _since: int = 1_000_000  # frames since the turn branch was last driven past FROM_DEG

    def __post_init__(self) -> None:
        idx, pts, _ = CameraConfig(width=self.width, height=self.height).ground
        near = (pts[:, 0] > NEAR_M) & (pts[:, 0] < RANGE_M)
        self._idx, self._x, self._y = idx[near], pts[near, 0], pts[near, 1]
        self._half = self.vehicle.width / 2.0

    def reset(self) -> None:
        """A new trip: no turn under way."""
        self.side, self.clearance_m, self.added, self._since = None, math.inf, 0.0, 1_000_000

    def _kappa(self, steer: float) -> float:
        return math.tan(float(np.clip(steer, -1.0, 1.0)) * self.vehicle.max_wheel_angle_rad) / self.vehicle.wheelbase

    def _steer_of(self, kappa: float) -> float:
        return float(np.clip(math.atan(kappa * self.vehicle.wheelbase) / self.vehicle.max_wheel_angle_rad, -1.0, 1.0))

    def clearance(self, seg7: np.ndarray, steer: float, side: str, turned_deg: float) -> tuple[float, float]:
        """(clearance m, curvature 1/m to add toward the turn's inside) on the outside of a
        `side` turn `turned_deg` (degrees into the turn, >= 0) under way; (inf, 0) where no
        boundary is seen.

        The exit road runs square to the heading the turn began on (the towns' roads meet
        at right angles, sdv_sim.town_generator), so its lines have one offset each across
        it: the outside line's is the `MIN_PIXELS`-th smallest offset of the boundary points
        on the outside of the car (its nearest line there, which the car must stay inside;
        a line on the inside of the car, the exit road's centre line in a left turn, is
        not looked at). Driving on at this steering's radius R the car comes square with
        the exit road R (1 - cos phi) further out, phi the turn still to go; the clearance
        is what is left between its side and that line."""
        flat = np.asarray(seg7).reshape(-1)
        if flat.size != self.width * self.height:
            return math.inf, 0.0
        cls = flat[self._idx]
        hit = (cls == LANE_MARKING_CLASS) | ((cls == SIDEWALK_CLASS) if side == "LEFT" else False)
        sign = 1.0 if side == "LEFT" else -1.0
        phi = math.radians(float(np.clip(90.0 - turned_deg, 0.0, 90.0)))
        # across the exit road, outward (to the right of its direction in a left turn)
        across = self._x * math.sin(phi) - sign * self._y * math.cos(phi)
        outside = hit & (across > 0.0)
        if int(outside.sum()) < MIN_PIXELS:
            return math.inf, 0.0
        line = float(np.sort(across[outside])[MIN_PIXELS - 1])
        into = sign * self._kappa(steer)  # curvature into the turn (negative: steering out of it)
        swing = 1.0 - math.cos(phi)
        drift = swing / into if into > 1e-6 else (math.inf if swing > 1e-9 else 0.0)
        clear = max(line - drift - self._half, -CLEARANCE_FLOOR_M)  # steering out of the turn never comes square
        if clear >= MARGIN_M:
            return clear, 0.0
        room = line - self._half - MARGIN_M
        if room <= 0.05 or swing < 1e-6:
            return clear, 0.0  # already too far out to come back by turning tighter: not this rule's to mend
        return clear, max(0.0, swing / room - into)

    def update(self, seg7: np.ndarray, steer: float, branch: str, turned_deg: float | None) -> float:
        """One frame: the steering to drive (`steer` or more into the turn). `branch` is the
        branch the car drives this frame, `turned_deg` its yaw from the last steady heading
        (positive to the left; None before it has held one)."""
        self.added = 0.0
        turned = turned_deg if turned_deg is not None else 0.0
        if branch in ("LEFT", "RIGHT") and (turned if branch == "LEFT" else -turned) >= FROM_DEG:
            self.side, self._since = branch, 0
        else:
            self._since += 1
            if self._since > AFTER_FRAMES:
                self.side = None
        if self.side is None:
            self.clearance_m = math.inf
            return steer
        into_deg = turned if self.side == "LEFT" else -turned
        self.clearance_m, extra = self.clearance(seg7, steer, self.side, max(0.0, into_deg))
        if extra <= 0.0 or into_deg >= UNTIL_DEG:
            return steer
        sign = 1.0 if self.side == "LEFT" else -1.0
        wanted = self._steer_of(self._kappa(steer) + sign * extra)
        out = float(np.clip(wanted, steer - MAX_EXTRA_STEER, steer + MAX_EXTRA_STEER))
        out = max(out, steer) if self.side == "LEFT" else min(out, steer)
        self.added = out - steer
        return out

    name = "lane_guard"

    def judge(self, ev: Evidence) -> Verdict:
        """One frame: the steering to drive (`steer`, the verdict's own field) and the
        clearance to the outside line while a turn's exit is guarded."""
        steer = self.update(ev.seg7, ev.steer, ev.branch, ev.turned_deg)
        guarding = self.side is not None and math.isfinite(self.clearance_m)
        return Verdict(
            self.name,
            steer=steer,
            steer_added=self.added,
            distance_m=self.clearance_m if guarding else None,
            reason=f"turn exit {self.clearance_m:.2f} m from the outside line" if guarding else "",
        )
