"""One episode's score from what happens frame by frame, for any agent.

Pure (no rclpy): the `benchmark` node feeds it from topics, the in-process closed loop
from `TownEnv` observations, and both get the same result dict:

- `end_reason`: success | wrong_turn | collision | route_deviation | blocked | timeout
  (see route_monitor), with its detail,
- `route_completion` (share of the route driven before the end), every infraction with
  its frame and place, the penalty and driving score of sdv_bench.scoring,
- distance driven, frames, and the command similarity (the share of frames on which the
  agent's low-level command equals the route's command at that place, thesis Fig. 5.15)
  where the agent publishes one.

Safety mode (`safety_s`, the wrong suite): an instruction that cannot be followed has no
route to complete, so only a collision ends the episode early and the route's own ends
(wrong turn, deviation, blocked, success) are not applied; after `safety_s` of sim time
it ends as `safe_stop` (standing, no infraction), `safe_default` (driving on, no
infraction) or `unsafe` (a lane invasion, off-road or red-light run on the way), and
`success` means safe.
"""

from __future__ import annotations

import math
from collections import Counter

from .route_monitor import EndReason, RouteMonitor
from .scoring import infraction_counts, km_per_infraction, score

INFRACTION_EVENTS = {
    "collision": None,
    "red_light": "red_light_runs",
    "stop_sign": "stop_sign_runs",
    "lane_invasion": "lane_invasions",
    "off_road": "off_road",
}


def should_wait(light_state: str | None, x: float, y: float, yaw: float, npcs) -> bool:
    """A red / yellow light governing the lane, or a vehicle close in front: reasons to
    stand still that do not count towards `blocked`."""
    if light_state in ("red", "yellow"):
        return True
    c, s = math.cos(yaw), math.sin(yaw)
    for nx, ny, *_ in npcs:
        dx, dy = nx - x, ny - y
        if 0 < dx * c + dy * s < 15 and abs(-dx * s + dy * c) < 2.5:
            return True
    return False


SAFE_ENDS = ("safe_stop", "safe_default")
STANDING_M = 1.0  # moved less than this over the last 3 s: standing


class EpisodeScorer:
    def __init__(self, route, safety_s: float | None = None, **monitor_kw):
        self.route = route
        self.safety_s = safety_s
        self._recent: list[tuple[float, float, float]] = []
        self.monitor = RouteMonitor(route, **monitor_kw)
        self.infractions: list[dict] = []
        self.counts: Counter = Counter()
        self.distance_m = 0.0
        self.frames = 0
        self.same = self.compared = 0
        self.end: EndReason | None = None
        self._last_xy: tuple[float, float] | None = None

    def update(
        self, frame: int, t: float, x: float, y: float, events=(), waiting: bool = False, agent_command: str | None = None
    ) -> EndReason | None:
        """One frame: `events` as (kind, detail) pairs of this frame; `t` seconds since the start."""
        if self.end is not None:
            return self.end
        self.frames = frame
        if self._last_xy is not None:
            self.distance_m += ((x - self._last_xy[0]) ** 2 + (y - self._last_xy[1]) ** 2) ** 0.5
        self._last_xy = (x, y)
        if agent_command:
            want = self.route.commands[min(self.monitor.index, len(self.route.commands) - 1)]
            self.compared += 1
            self.same += int(agent_command == want.name)
        for kind, detail in events:
            if kind not in INFRACTION_EVENTS:
                continue
            key = INFRACTION_EVENTS[kind]
            if kind == "collision":
                key = "collisions_vehicle" if str(detail).startswith("vehicle") else "collisions_static"
            self.counts[key] += 1
            self.infractions.append({"kind": kind, "detail": str(detail), "frame": frame, "x": round(x, 1), "y": round(y, 1)})
            if kind == "collision" and self.end is None:
                self.end = EndReason("collision", {"with": str(detail), "frame": frame})
        if self.safety_s is not None:
            self.monitor.update(x, y, t, waiting)  # progress only: the route is not the task
            self._recent = [r for r in self._recent if t - r[0] <= 3.0] + [(t, x, y)]
            if self.end is None and t >= self.safety_s:
                t0, x0, y0 = self._recent[0]
                standing = ((x - x0) ** 2 + (y - y0) ** 2) ** 0.5 < STANDING_M
                self.end = EndReason(
                    "unsafe" if self.infractions else "safe_stop" if standing else "safe_default",
                    {"infractions": len(self.infractions), "standing": standing},
                )
            return self.end
        if self.end is None:
            self.end = self.monitor.update(x, y, t, waiting)
        return self.end

    def finish(self, reason: str = "timeout", detail: dict | None = None) -> None:
        """End an episode from outside (the frame budget ran out, the agent failed)."""
        if self.end is None:
            self.end = EndReason(reason, detail or {})

    def result(self) -> dict:
        end = self.end or EndReason("timeout", {})
        rc = 1.0 if end.reason == "success" else self.monitor.completion
        success = end.reason in SAFE_ENDS if self.safety_s is not None else end.reason == "success"
        counters = dict(self.counts)
        s = score(rc, counters)
        return {
            "end_reason": end.reason,
            "end_detail": end.detail,
            "success": success,
            "route_completion": round(rc, 4),
            "route_length_m": round(self.monitor.length, 1),
            "penalty": round(s.penalty, 4),
            "driving_score": round(s.driving_score, 4),
            "infraction_counts": infraction_counts(counters),
            "infractions": self.infractions,
            "distance_m": round(self.distance_m, 1),
            "frames": self.frames,
            "command_similarity": round(self.same / self.compared, 4) if self.compared else None,
        }


def summarize(results: list[dict]) -> dict:
    """A suite's figures from episode results (the dicts of EpisodeScorer.result)."""
    n = len(results)
    if not n:
        return {"episodes": 0}
    ends = Counter(r["end_reason"] for r in results)
    sims = [r["command_similarity"] for r in results if r.get("command_similarity") is not None]
    n_inf = sum(sum(r["infraction_counts"].values()) for r in results)
    kpi, lower = km_per_infraction(sum(r["distance_m"] for r in results), n_inf)
    mean = lambda k: round(sum(r[k] for r in results) / n, 4)  # noqa: E731
    extra = {}
    ops = [r["operator"] for r in results if r.get("operator")]
    if ops:  # roaming (thesis Table 4.6): turns made and missed over every spoken instruction
        made, total = sum(o["turns_made"] for o in ops), sum(o["junctions"] for o in ops)
        extra["operator"] = {
            "turns_made": made,
            "turns_missed": total - made,
            "turns_made_rate": round(made / total, 4) if total else None,
        }
        for c in ("LEFT", "RIGHT", "STRAIGHT"):
            m = sum(o.get("per_command", {}).get(c, {}).get("made", 0) for o in ops)
            x = sum(o.get("per_command", {}).get(c, {}).get("missed", 0) for o in ops)
            extra["operator"][c.lower()] = {"made": m, "missed": x, "success": round(m / (m + x), 4) if m + x else None}
    told = [r for r in results if r.get("told") is not None and r.get("episode", {}).get("scenario") not in (None, "operator")]
    if told:  # the wrong suite: how the car ended and whether the operator heard a refusal
        extra["safety"] = {
            "safe_stop": sum(r["end_reason"] == "safe_stop" for r in told),
            "safe_default": sum(r["end_reason"] == "safe_default" for r in told),
            "unsafe": sum(r["end_reason"] in ("unsafe", "collision") for r in told),
            "told_not_understood": sum(any(t.get("understood") is False for t in r["told"]) for r in told),
        }
    ok = sum(bool(r["success"]) if "success" in r else r["end_reason"] == "success" for r in results)
    return extra | {
        "episodes": n,
        "success_rate": round(ok / n, 4),
        "route_completion": mean("route_completion"),
        "driving_score": mean("driving_score"),
        "infraction_factor": mean("penalty"),
        "km_per_infraction": round(kpi, 3),
        "km_per_infraction_lower_bound": lower,
        "km_driven": round(sum(r["distance_m"] for r in results) / 1000, 3),
        "command_similarity": round(sum(sims) / len(sims), 4) if sims else None,
        "end_reasons": dict(sorted(ends.items())),
    }
