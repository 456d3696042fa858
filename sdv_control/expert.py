"""The expert driver: local planner, lateral and longitudinal PID, traffic rules.

It follows a planned `Route` and labels each frame with the low-level command it is
executing. Its view of the world (`WorldView`) is privileged, as CARLA's autopilot is:
the ego's traffic light and stop sign (the sim's ground truth), NPC poses, and the town
map with its light timing (for whether crossing traffic may come).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sdv_sim.commands import LowLevelCommand as C
from sdv_sim.dynamics import VehicleParams
from sdv_sim.geometry import wrap_angle
from sdv_sim.town import LANE_STEP, Town
from sdv_sim.traffic import NPC_LENGTH, connector_conflicts

from .behaviour import Behaviour, get_behaviour
from .noise import SteeringNoise
from .pid import PID
from .route_planner import Route

SPEED_TAU_S = 0.5
MAX_COORD_M = 1e6  # an NPC farther out than this is bad input, never a lead car


@dataclass(frozen=True)
class WorldView:
    t: float  # episode time (s), for light timing
    x: float
    y: float
    yaw: float
    speed: float
    light_state: str | None = None  # the ego lane's light within 25 m
    light_distance: float | None = None
    stop_sign_id: int | None = None  # a stop sign within 25 m ahead
    stop_sign_distance: float | None = None
    npcs: tuple[tuple[float, float, float, float], ...] = ()


@dataclass
class ExpertOutput:
    steer: float  # the expert's clean control: what the dataset labels
    throttle: float
    brake: float
    command: C
    target_speed: float
    reason: str  # what limits the speed: cruise, curve, red_light, ...
    route_index: int
    remaining_m: float
    done: bool
    executed: tuple[float, float, float] = (0.0, 0.0, 0.0)  # with steering noise
    lateral_error_m: float = 0.0
    heading_error_rad: float = 0.0  # the car's yaw against the route's heading, + = left of it


@dataclass
class Expert:
    town: Town
    route: Route
    behaviour: Behaviour | str = "normal"
    noise: SteeringNoise | None = None
    dt: float = 0.1
    vehicle: VehicleParams = field(default_factory=VehicleParams)

    def __post_init__(self) -> None:
        # given by name or as figures; kept as figures
        self.b: Behaviour = get_behaviour(self.behaviour) if isinstance(self.behaviour, str) else self.behaviour
        self.behaviour = b = self.b
        self.speed_pid = PID(b.speed_kp, b.speed_ki, 0.0, -1.0, 1.0, integral_limit=3.0)
        self._cum = self.route.cumulative()
        wp = self.route.waypoints
        hd = np.arctan2(np.gradient(wp[:, 1]), np.gradient(wp[:, 0]))
        self._heading = hd
        dh = np.abs(np.diff(np.unwrap(hd)))
        self._curvature = np.concatenate([[0.0], dh / np.maximum(np.diff(self._cum), 1e-6)])
        self._idx = 0
        self._served_signs: set[int] = set()
        self._conflicts = connector_conflicts(self.town)
        self._prev_alpha: float | None = None
        self._junctions = list(self.route.junctions)
        self._stop_at: tuple[int, int] | None = None
        self._prev_target: float | None = None

    # --- route progress -------------------------------------------------------------------
    def _progress(self, x: float, y: float) -> tuple[int, float, float]:
        wp = self.route.waypoints
        lo, hi = max(self._idx - 2, 0), min(self._idx + 12, len(wp))
        d = np.hypot(wp[lo:hi, 0] - x, wp[lo:hi, 1] - y)
        k = int(np.argmin(d))
        self._idx = lo + k
        i = self._idx
        # Signed lateral offset from the route segment at i (+ = left of the route).
        j = min(i + 1, len(wp) - 1)
        seg = wp[j] - wp[i] if j != i else wp[i] - wp[max(i - 1, 0)]
        seg = seg / (np.linalg.norm(seg) + 1e-9)
        rel = np.array([x, y]) - wp[i]
        along = float(rel @ seg)
        lat = float(seg[0] * rel[1] - seg[1] * rel[0])
        return i, float(self._cum[i] + along), lat

    def _point_at(self, dist: float) -> np.ndarray:
        wp = self.route.waypoints
        dist = min(max(dist, 0.0), self._cum[-1])
        return np.array([np.interp(dist, self._cum, wp[:, 0]), np.interp(dist, self._cum, wp[:, 1])])

    # --- speed constraints ----------------------------------------------------------------
    def _stop_speed(self, dist: float, a: float, v_end: float = 0.0) -> float:
        """Highest speed from which braking at `a` reaches v_end within dist, allowing for
        the controller's lag (it acts about SPEED_TAU_S late)."""
        dist -= 0.5 * SPEED_TAU_S * math.sqrt(v_end * v_end + 2.0 * a * max(dist, 0.0))
        return math.sqrt(v_end * v_end + 2.0 * a * max(dist, 0.0))

    def _lead_gap(self, d_cur: float, npcs) -> tuple[float, float]:
        """Bumper-to-bumper gap to the first NPC on the route ahead, and its speed."""
        if not npcs:
            return math.inf, 0.0
        ahead = (self._cum >= d_cur - 1.0) & (self._cum <= d_cur + 50.0)
        pts = self.route.waypoints[ahead]
        cum = self._cum[ahead]
        if len(pts) < 2:
            return math.inf, 0.0
        dense_n = max(int((cum[-1] - cum[0]) / 0.5), 2)
        t = np.linspace(cum[0], cum[-1], dense_n)
        px = np.interp(t, cum, pts[:, 0])
        py = np.interp(t, cum, pts[:, 1])
        best, v_lead = math.inf, 0.0
        for nx, ny, _nyaw, nv in npcs:
            if not (abs(nx) < MAX_COORD_M and abs(ny) < MAX_COORD_M):
                continue  # NaN or absurd (a corrupt ground-truth message): not on the route ahead
            d = np.hypot(px - nx, py - ny)
            k = int(np.argmin(d))
            if d[k] < 1.9:
                gap = t[k] - d_cur - (self.vehicle.length + NPC_LENGTH) / 2.0
                if -self.vehicle.length < gap < best:
                    best, v_lead = gap, nv
        return best, v_lead

    def _must_yield(self, junction, t: float, npcs) -> bool:
        """Whether an NPC in or about to enter the junction would cross our connector."""
        mine = self._conflicts.get(junction.connector, set())
        if not mine:
            return False
        town = self.town
        for nx, ny, nyaw, nv in npcs:
            hit = town.nearest_lane(nx, ny, nyaw, max_dist=2.5)
            if hit is None:
                continue
            lane = town.lanes[hit[0]]
            if lane.kind == "connector":
                if lane.id in mine:
                    return True
                continue
            if lane.node != junction.node:
                continue
            to_line = lane.length - hit[1] * LANE_STEP
            light = town.lights_by_lane.get(lane.id)
            if light is not None and town.light_state(light, t) == "red":
                continue
            if light is not None and nv < 0.3:
                continue  # waiting on its green to turn: it yields to us once we are inside
            if to_line < 6.0 or to_line / max(nv, 0.5) < self.b.yield_time_s:
                if any(c in mine for c in lane.successors):
                    return True
        return False

    def _longitudinal(self, target: float, v: float) -> tuple[float, float]:
        """Speed PID around a model feedforward: the acceleration that closes the speed
        error in `SPEED_TAU_S`, turned into throttle or brake through the car's known
        engine, brake and resistance figures; the PID trims what the model misses."""
        vp = self.vehicle
        if target < 0.05 and v < 0.3:
            self.speed_pid.reset()
            return 0.0, 0.6
        # Feedforward of the planned deceleration, so a falling target is tracked, not chased.
        a_ff = 0.0 if self._prev_target is None else min(0.0, max(-6.0, (target - self._prev_target) / self.dt))
        self._prev_target = target
        a_des = max(-7.0, min(2.5, (target - v) / SPEED_TAU_S + a_ff))
        a_des += self.speed_pid(target, v, self.dt)
        resist = vp.rolling + vp.drag * v * v
        if a_des + resist >= 0.0:
            authority = vp.max_accel * max(0.05, 1.0 - v / vp.top_speed)
            return max(0.0, min(0.85, (a_des + resist) / authority)), 0.0
        return 0.0, max(0.0, min(1.0, -(a_des + resist) / vp.max_brake))

    # --- control --------------------------------------------------------------------------
    def step(self, w: WorldView) -> ExpertOutput:  # noqa: C901 (over the cap of 15: to split, issue 34)
        b, vp, dt = self.b, self.vehicle, self.dt
        i, d_cur, lat = self._progress(w.x, w.y)
        remaining = float(self._cum[-1] - d_cur)
        command = self.route.commands[min(i + 1, len(self.route.commands) - 1)]
        # Lateral: pure-pursuit geometry to a lookahead point, with a damping term.
        ld = b.lookahead_base_m + b.lookahead_gain_s * w.speed
        tx, ty = self._point_at(d_cur + ld)
        alpha = wrap_angle(math.atan2(ty - w.y, tx - w.x) - w.yaw)
        delta = math.atan2(2.0 * vp.wheelbase * math.sin(alpha), ld)
        d_alpha = 0.0 if self._prev_alpha is None else wrap_angle(alpha - self._prev_alpha) / dt
        self._prev_alpha = alpha
        steer = max(-1.0, min(1.0, delta / vp.max_wheel_angle_rad + b.steer_kd * d_alpha))

        # Longitudinal: the lowest of every speed constraint ahead.
        lane = self.town.lanes[self.route.lane_of_waypoint[i]]
        v_cap = min(b.max_speed_kmh, lane.speed_limit_kmh - b.speed_limit_margin_kmh) / 3.6
        target, reason = v_cap, "cruise"
        a = b.comfort_decel
        ahead = (self._cum > d_cur) & (self._cum < d_cur + 40.0)
        for k in np.nonzero(ahead)[0]:
            kappa = self._curvature[k]
            if kappa > 1e-3:
                v_curve = math.sqrt(b.turn_lateral_accel / kappa)
                v = self._stop_speed(self._cum[k] - d_cur, a, v_curve)
                if v < target:
                    target, reason = v, "curve"
        front = vp.length / 2.0
        if w.light_state in ("red", "yellow") and w.light_distance is not None:
            d_line = w.light_distance - 1.0
            can_stop = w.speed**2 / (2 * 4.0) < w.light_distance
            if w.light_state == "red" or can_stop:
                v = self._stop_speed(d_line, a)
                if v < target:
                    target, reason = v, f"{w.light_state}_light"
        next_j = next((j for j in self._junctions if j.distance_m > d_cur + front - 0.5), None)
        if w.stop_sign_id is not None and w.stop_sign_id not in self._served_signs and next_j is not None:
            # Remember the junction: the sign leaves the view before the car reaches the line.
            self._stop_at = (next_j.node, w.stop_sign_id)
        if self._stop_at is not None and next_j is not None and next_j.node == self._stop_at[0]:
            d_line = next_j.distance_m - d_cur - front - 1.0
            if w.speed < 0.05 and d_line < 3.0:
                self._served_signs.add(self._stop_at[1])
                self._stop_at = None
            else:
                v = self._stop_speed(d_line, a)
                if v < target:
                    target, reason = v, "stop_sign"
        if next_j is not None:
            d_line = next_j.distance_m - d_cur - front - 1.0
            if d_line < 20.0 and self._must_yield(next_j, w.t, w.npcs):
                v = self._stop_speed(d_line, a)
                if v < target:
                    target, reason = v, "yield"
        gap, v_lead = self._lead_gap(d_cur, w.npcs)
        if math.isfinite(gap):
            d = gap - b.min_gap_m - w.speed * b.time_gap_s * 0.5
            v = self._stop_speed(d, a, v_lead) if d > 0 else 0.0
            if v < target:
                target, reason = v, "lead_vehicle"
        v_goal = self._stop_speed(remaining - 0.5, a)
        if v_goal < target:
            target, reason = v_goal, "destination"
        target = max(0.0, target)

        throttle, brake = self._longitudinal(target, w.speed)
        done = remaining < 2.5 and w.speed < 0.1
        noisy = steer + (self.noise(w.t, w.speed) if self.noise else 0.0)
        executed = (max(-1.0, min(1.0, noisy)), throttle, brake)
        heading_error = wrap_angle(w.yaw - float(self._heading[i]))
        return ExpertOutput(steer, throttle, brake, command, target, reason, i, remaining, done, executed, lat, heading_error)
