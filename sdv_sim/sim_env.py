"""The simulator's Python face: `TownEnv`, with gymnasium-style reset / step.

No rclpy here: tests, data collection and the benchmark drive it in-process, and the
`town_sim` node is a thin wrapper around it. A (town family, town seed, episode seed)
triple fixes everything: the town, the spawn, the NPCs and the weather noise, so the
same seeds and the same controls give the same run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from .camera import CameraConfig
from .dynamics import VehicleParams, VehicleState, step_vehicle, stopped
from .infractions import Counters, Event, InfractionMonitor
from .postfx import apply_weather
from .scene import TownScene
from .town import Town
from .town_generator import FAMILIES, generate_town
from .traffic import Traffic
from .weather import PRESETS, get_weather

GT_RANGE_M = 25.0  # thesis: lights, speed limits and stop signs "within 25 m"


@dataclass(frozen=True)
class SimConfig:
    camera: CameraConfig = field(default_factory=CameraConfig)
    renderer: str = "tiny"
    render: bool = True  # False: no images (fast runs of the expert)
    dt: float = 0.1  # 10 FPS, as the thesis
    cull_distance: float = 90.0
    max_frames: int = 100_000
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    gnss_origin: tuple[float, float] = (48.137, 11.575)
    gnss_noise_m: float = 0.5
    min_building_pixels: int = 30


@dataclass(frozen=True)
class EpisodeConfig:
    family: str = "dense"
    town_seed: int = 0
    episode_seed: int = 0
    weather: str = "clear_noon"
    npc_count: int = 0
    spawn: tuple[int, float] | None = None  # (road lane id, metres along it)

    def validate(self) -> None:
        if self.family not in FAMILIES:
            raise ValueError(f"unknown town family {self.family!r}; choose one of {', '.join(FAMILIES)}")
        for name in ("town_seed", "episode_seed", "npc_count"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise ValueError(f"{name} must be a non-negative integer, got {v!r}")
        if self.weather not in PRESETS:
            raise ValueError(f"unknown weather {self.weather!r}; choose one of {', '.join(PRESETS)}")


@dataclass(frozen=True)
class LightGT:
    id: int
    state: str
    distance_m: float


def sign_ahead(signs, kind: str, fx: float, fy: float, yaw: float, range_m: float = GT_RANGE_M):
    """(sign, metres ahead) of the nearest sign of `kind` that faces a car whose front is
    at (fx, fy) heading `yaw`, ahead within `range_m` on its side of the road; None if
    there is none. Pure, so a trainer can label recorded poses with the simulator's rule."""
    c, s = math.cos(yaw), math.sin(yaw)
    best = None
    for sg in signs:
        if sg.kind != kind:
            continue
        if -(sg.facing[0] * c + sg.facing[1] * s) < 0.8:
            continue  # not facing this car
        rx, ry = sg.position[0] - fx, sg.position[1] - fy
        along, lat = rx * c + ry * s, -rx * s + ry * c
        if 0.0 <= along <= range_m and -6.0 <= lat <= 1.0:
            if best is None or along < best[1]:
                best = (sg, along)
    return best


@dataclass(frozen=True)
class SignGT:
    id: int
    value: int
    distance_m: float


@dataclass(frozen=True)
class VisibleBuilding:
    id: int
    description: str
    pixels: int
    distance_m: float


@dataclass
class Observation:
    frame: int
    time: float
    rgb: np.ndarray | None
    depth: np.ndarray | None
    semantic: np.ndarray | None
    x: float
    y: float
    yaw: float
    speed: float
    yaw_rate: float
    accel_long: float
    accel_lat: float
    wheel_angle: float
    gnss: tuple[float, float, float]
    lane_id: int | None
    speed_limit_kmh: int
    traffic_light: LightGT | None
    speed_limit_sign: SignGT | None
    stop_sign: SignGT | None
    visible_buildings: list[VisibleBuilding]
    npcs: list[tuple[float, float, float, float]]  # NPC (x, y, yaw, speed), privileged
    events: list[Event]
    counters: Counters
    control: tuple[float, float, float]
    control_status: str


def validate_control(steer: float, throttle: float, brake: float) -> tuple[tuple[float, float, float], str]:
    """('ok' | 'clamped' | 'invalid'). A non-finite value makes the whole command invalid:
    the car then brakes fully with the wheel straight, and the caller counts it."""
    try:
        vals = tuple(float(v) for v in (steer, throttle, brake))
    except (TypeError, ValueError):
        return (0.0, 0.0, 1.0), "invalid"
    if not all(math.isfinite(v) for v in vals):
        return (0.0, 0.0, 1.0), "invalid"
    s, t, b = vals
    cs, ct, cb = min(1.0, max(-1.0, s)), min(1.0, max(0.0, t)), min(1.0, max(0.0, b))
    return (cs, ct, cb), ("ok" if (cs, ct, cb) == (s, t, b) else "clamped")


class TownEnv:
    """One ego car in one town. `reset` starts an episode, `step` advances 0.1 s."""

    def __init__(self, config: SimConfig | None = None):
        self.config = config or SimConfig()
        self.town: Town | None = None
        self.scene: TownScene | None = None
        self._episode: EpisodeConfig | None = None

    @property
    def current_town(self) -> Town:
        if self.town is None:
            raise RuntimeError("TownEnv: call reset() before stepping")
        return self.town

    @property
    def _episode_now(self) -> EpisodeConfig:
        if self._episode is None:
            raise RuntimeError("TownEnv: call reset() before stepping")
        return self._episode

    # --- episode ------------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: EpisodeConfig | dict | None = None) -> tuple[Observation, dict]:
        ep = options if isinstance(options, EpisodeConfig) else EpisodeConfig(**(options or {}))
        if seed is not None:
            ep = replace(ep, episode_seed=int(seed))
        ep.validate()
        if self.town is None or (self.town.family, self.town.seed) != (ep.family, ep.town_seed):
            self.close()
            self.town = generate_town(ep.family, ep.town_seed)
            if self.config.render:
                self.scene = TownScene(self.town, self.config.camera, self.config.renderer, self.config.cull_distance)
        town = self.town
        self._episode = ep
        self.weather = get_weather(ep.weather)
        self.rng = np.random.default_rng([0xE915, ep.town_seed, ep.episode_seed])
        if ep.spawn is not None:
            lane, s = ep.spawn
            if not (0 <= lane < len(town.lanes)) or town.lanes[lane].kind != "road":
                raise ValueError(f"spawn lane {lane} is not a road lane of {town.name}")
        else:
            lane, s = town.spawn_points[int(self.rng.integers(len(town.spawn_points)))]
        x, y, yaw = town.lane_pose(lane, s)
        self.state = VehicleState(x, y, yaw)
        self.frame, self.time = 0, 0.0
        from .ground import GroundMap

        ground = self.scene.ground if self.scene else GroundMap(town)
        vp = self.config.vehicle
        self.monitor = InfractionMonitor(town, ground, vp.length, vp.width)
        self.traffic = Traffic(town, ep.npc_count, self.rng, avoid=(x, y))
        if self.scene:
            self.scene.set_npcs([n.color for n in self.traffic.npcs])
        self._limit = town.lanes[lane].speed_limit_kmh
        self._control = (0.0, 0.0, 0.0)
        self._status = "ok"
        obs = self._observe([])
        return obs, {"town": town.name, "episode": ep}

    def step(self, steer: float, throttle: float, brake: float) -> tuple[Observation, float, bool, bool, dict]:
        """Apply a control for one frame: (obs, reward, terminated, truncated, info).

        The reward is the distance driven this frame; sdv scores episodes in sdv_bench,
        not with rewards, so it is there only to keep the gymnasium shape.
        """
        if self.town is None:
            raise RuntimeError("call reset() before step()")
        cfg = self.config
        (s, t, b), status = validate_control(steer, throttle, brake)
        c = self.monitor.counters
        if status == "invalid":
            c.invalid_controls += 1
        elif status == "clamped":
            c.clamped_controls += 1
        self._control, self._status = (s, t, b), status
        prev = self.state
        ego_lane = self._lane_of(prev.x, prev.y, prev.yaw)
        vp = cfg.vehicle
        self.traffic.step(cfg.dt, self.time, (prev.x, prev.y, prev.yaw, vp.length, vp.width), ego_lane)
        cand = step_vehicle(prev, s, t, b, cfg.dt, vp)
        npcs = self.traffic.footprints()
        hits = self.monitor.collisions(cand.x, cand.y, cand.yaw, npcs)
        self.state = self._contact_pose(prev, cand, npcs) if hits else cand
        self.frame += 1
        self.time = self.frame * cfg.dt
        st = self.state
        dist = math.hypot(st.x - prev.x, st.y - prev.y)
        fx, fy = st.x + math.cos(st.yaw) * vp.length / 2, st.y + math.sin(st.yaw) * vp.length / 2
        front_lane = self._lane_of(fx, fy, st.yaw)
        events = self.monitor.update(self.frame, self.time, st.x, st.y, st.yaw, st.speed, hits, front_lane, dist, npcs)
        if status != "ok":
            events.append(Event(f"{status}_control", f"{steer!r}, {throttle!r}, {brake!r}", self.frame))
        obs = self._observe(events)
        return obs, dist, False, self.frame >= cfg.max_frames, {}

    def _contact_pose(self, prev: VehicleState, cand: VehicleState, npcs) -> VehicleState:
        """The car stops where it touched: the last collision-free point between the two
        poses (bisection), at rest. A car already overlapping stays where it was."""
        lo, hi = 0.0, 1.0
        dyaw = (cand.yaw - prev.yaw + math.pi) % (2 * math.pi) - math.pi
        for _ in range(7):
            mid = (lo + hi) / 2
            if self.monitor.collisions(
                prev.x + (cand.x - prev.x) * mid, prev.y + (cand.y - prev.y) * mid, prev.yaw + dyaw * mid, npcs
            ):
                hi = mid
            else:
                lo = mid
        return stopped(
            replace(
                prev,
                x=prev.x + (cand.x - prev.x) * lo,
                y=prev.y + (cand.y - prev.y) * lo,
                yaw=prev.yaw + dyaw * lo,
                wheel_angle=cand.wheel_angle,
            )
        )

    def peek(self, x: float, y: float, yaw: float) -> Observation:
        """What the car would observe standing at (x, y, yaw) now, without stepping or
        changing the episode (used to choose landmarks from the driver's view)."""
        saved = self.state
        self.state = VehicleState(x, y, yaw)
        try:
            return self._observe([])
        finally:
            self.state = saved

    def count_lockstep_timeout(self) -> None:
        self.monitor.counters.lockstep_timeouts += 1

    # --- observation --------------------------------------------------------------------
    def _lane_of(self, x: float, y: float, yaw: float) -> int | None:
        hit = self.current_town.nearest_lane(x, y, yaw, max_dist=3.0)
        return hit[0] if hit else None

    def _observe(self, events: list[Event]) -> Observation:
        town, st = self.current_town, self.state
        t = self.time
        lane_id = self._lane_of(st.x, st.y, st.yaw)
        if lane_id is not None and town.lanes[lane_id].kind == "road":
            self._limit = town.lanes[lane_id].speed_limit_kmh
        rgb = depth = semantic = None
        visible: list[VisibleBuilding] = []
        if self.scene:
            self.scene.move_npcs([(n.x, n.y, n.yaw) for n in self.traffic.npcs])
            self.scene.set_light_states([town.light_state(lt, t) for lt in town.lights])
            rgbf, depth, semantic, uids = self.scene.render(st.x, st.y, st.yaw, self.weather)
            rgb = apply_weather(rgbf, depth, self.weather, self.frame, self._episode_now.episode_seed)
            visible = self._visible_buildings(uids)
        return Observation(
            frame=self.frame,
            time=t,
            rgb=rgb,
            depth=depth,
            semantic=semantic,
            x=st.x,
            y=st.y,
            yaw=st.yaw,
            speed=st.speed,
            yaw_rate=st.yaw_rate,
            accel_long=st.accel,
            accel_lat=st.speed * st.yaw_rate,
            wheel_angle=st.wheel_angle,
            gnss=self._gnss(st.x, st.y),
            lane_id=lane_id,
            speed_limit_kmh=self._limit,
            traffic_light=self._light_gt(),
            speed_limit_sign=self._sign_gt("speed_limit"),
            stop_sign=self._sign_gt("stop"),
            visible_buildings=visible,
            npcs=[(n.x, n.y, n.yaw, n.speed) for n in self.traffic.npcs],
            events=events,
            counters=replace(self.monitor.counters),
            control=self._control,
            control_status=self._status,
        )

    def _gnss(self, x: float, y: float) -> tuple[float, float, float]:
        lat0, lon0 = self.config.gnss_origin
        n = self.rng.normal(0.0, self.config.gnss_noise_m, 2) if self.config.gnss_noise_m else (0, 0)
        r = 6378137.0
        lat = lat0 + math.degrees((y + n[1]) / r)
        lon = lon0 + math.degrees((x + n[0]) / (r * math.cos(math.radians(lat0))))
        return lat, lon, 0.0

    def _front(self) -> tuple[float, float]:
        st, L = self.state, self.config.vehicle.length
        return st.x + math.cos(st.yaw) * L / 2, st.y + math.sin(st.yaw) * L / 2

    def _light_gt(self) -> LightGT | None:
        """The light governing the ego's lane, if its stop line is within 25 m ahead."""
        fx, fy = self._front()
        lane_id = self._lane_of(fx, fy, self.state.yaw)
        if lane_id is None:
            return None
        light = self.current_town.lights_by_lane.get(lane_id)
        if light is None:
            return None
        d = math.hypot(light.stop_line[0] - fx, light.stop_line[1] - fy)
        if d > GT_RANGE_M:
            return None
        return LightGT(light.id, self.current_town.light_state(light, self.time), d)

    def _sign_gt(self, kind: str) -> SignGT | None:
        """The nearest sign of a kind that faces the ego, ahead within 25 m, on its side."""
        fx, fy = self._front()
        got = sign_ahead(self.current_town.signs, kind, fx, fy, self.state.yaw)
        return None if got is None else SignGT(got[0].id, got[0].value, got[1])

    def _visible_buildings(self, uids: np.ndarray) -> list[VisibleBuilding]:
        ids, counts = np.unique(uids[uids >= 0], return_counts=True)
        eye_x, eye_y = self.state.x, self.state.y
        out = []
        for uid, n in zip(ids.tolist(), counts.tolist(), strict=False):
            bid = self.scene.building_of_uid.get(uid) if self.scene else None
            if bid is None or n < self.config.min_building_pixels:
                continue
            b = self.current_town.buildings[bid]
            x0, y0, x1, y1 = b.footprint
            dx = max(x0 - eye_x, 0.0, eye_x - x1)
            dy = max(y0 - eye_y, 0.0, eye_y - y1)
            out.append(VisibleBuilding(bid, b.description, int(n), math.hypot(dx, dy)))
        out.sort(key=lambda v: v.distance_m)
        return out

    def close(self) -> None:
        if self.scene:
            self.scene.close()
        self.scene = None
        self.town = None
