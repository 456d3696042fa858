"""The memory policy's training labels from a recorded episode: where the car was in its
route's junctions on every frame (in a junction, the sides its junction offers, the
progress features so far), re-planned from episode.json alone. Training's, not the run
time's: the tracker (rules/progress.py) must find the same things from the camera."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sdv_control.policy.network.inputs import PROGRESS_DIM
from sdv_control.policy.rules.progress import SIDE_LEAD_M, JunctionPassed, progress_features


@dataclass(frozen=True)
class RouteProgress:
    """Per-frame training labels of one episode, from its route and the car's poses."""

    in_junction: np.ndarray  # (n,) 0/1: on a junction's connector
    offers_left: np.ndarray  # (n,) 0/1, or -1 where no junction is near
    offers_right: np.ndarray
    features: np.ndarray  # (n, PROGRESS_DIM)


def route_distance(waypoints: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Distance along the route of each pose, searched forward from the previous one
    (a route may pass near itself; a car moves at most a few metres a frame)."""
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(waypoints, axis=0).T))])
    out = np.zeros(len(x))
    k = 0
    for i in range(len(x)):
        lo, hi = max(0, k - 3), min(len(waypoints), k + 20)
        d = np.hypot(waypoints[lo:hi, 0] - x[i], waypoints[lo:hi, 1] - y[i])
        k = lo + int(np.argmin(d))
        out[i] = cum[k]
    return out


def route_progress(meta: dict, x: np.ndarray, y: np.ndarray) -> RouteProgress:
    """Labels of one recorded episode: its town is regenerated from (family, seed) and its
    route re-planned along the recorded lanes, so nothing but episode.json is needed."""
    from sdv_control.route_planner import LanePosition, RoutePlanner, turns_offered
    from sdv_sim.town_generator import generate_town

    town = generate_town(meta["town"]["family"], int(meta["town"]["seed"]))
    r = meta["route"]
    route = RoutePlanner(town).route_along(
        list(r["lanes"]),
        LanePosition(int(r["start"][0]), float(r["start"][1])),
        LanePosition(int(r["goal"][0]), float(r["goal"][1])),
    )
    d = route_distance(route.waypoints, np.asarray(x, np.float64), np.asarray(y, np.float64))
    n = len(d)
    in_j = np.zeros(n, np.float32)
    left = np.full(n, -1.0, np.float32)
    right = np.full(n, -1.0, np.float32)
    spans = []
    for k, jn in enumerate(route.junctions):
        turns = turns_offered(town, route, k)
        spans.append(
            (jn.distance_m, route.junction_exit_m(k), JunctionPassed(jn.command.name, "LEFT" in turns, "RIGHT" in turns))
        )
    feats = np.zeros((n, PROGRESS_DIM), np.float32)
    for i in range(n):
        passed = []
        for start, end, j in spans:
            if d[i] > end:
                passed.append(j)
            elif start - SIDE_LEAD_M <= d[i]:
                left[i], right[i] = float(j.offers_left), float(j.offers_right)
                in_j[i] = float(start <= d[i])
                break
            else:
                break
        feats[i] = progress_features(passed)
    return RouteProgress(in_j, left, right, feats)
