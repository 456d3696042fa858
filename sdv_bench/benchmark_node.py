"""Node `benchmark`: scores whatever drives, one episode at a time, from the graph's topics.

The runner hands it each episode's definition on `benchmark/episode` (std_msgs/String
JSON, latched): `{"id", "family", "town_seed", "start": [lane, s], "goal": [lane, s],
"lanes": [...], "start_time": <sim seconds of the episode's first frame>, "instruction":
{...}, "endings": "leaderboard" | "strict"}`, and `"safety_s"` for an instruction that cannot be followed (scored on safety over
that much sim time: EpisodeScorer's safety mode). The node rebuilds the route (the same town and lane sequence the expert would
follow) and, for every frame stamped at or after `start_time`, feeds an EpisodeScorer
with the pose (vehicle/odometry), the frame's infractions (sim/events), whether there was
a reason to wait (sim/ground_truth light state, sim/npc_poses) and the agent's low-level
command where it publishes one (policy/prediction where a policy drives, else
expert/command). It publishes
`benchmark/status` (JSON, every `status_every` frames) and, when the episode ends, its
result on `benchmark/result` (JSON, latched). A malformed definition is logged and
answered with a result whose end_reason is `invalid_episode`; the node keeps serving.
"""

from __future__ import annotations

import json

from geometry_msgs.msg import PoseArray
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sdv_interfaces.msg import ExpertCommand, GroundTruth, PolicyPrediction, SimEvents
from std_msgs.msg import String

from sdv_base import safe_json
from sdv_base.node_main import ranged, run_node
from sdv_base.ros_graph import EVENTS, LATCHED, reliable
from sdv_bench.scoring.episode_scorer import EpisodeScorer, should_wait
from sdv_sim import ros_io

RELIABLE = EVENTS  # a frame's parts may arrive in bursts; none may be lost


def route_of(defn: dict):
    """The instructed route of an episode definition (raises ValueError / KeyError)."""
    from sdv_control.route_planner import LanePosition, RoutePlanner
    from sdv_sim.town_generator import generate_town

    town = generate_town(str(defn["family"]), int(defn["town_seed"]))
    planner = RoutePlanner(town)
    start, goal = (
        LanePosition(int(defn["start"][0]), float(defn["start"][1])),
        LanePosition(int(defn["goal"][0]), float(defn["goal"][1])),
    )
    return town, planner.route_along([int(v) for v in defn["lanes"]], start, goal)


class BenchmarkNode(Node):
    def __init__(self, **kwargs):
        super().__init__("benchmark", **kwargs)
        self.declare_parameter("status_every", 10, ranged("publish benchmark/status every this many frames", 1, 1_000_000))
        self.declare_parameter("max_frames", 3000, ranged("end an episode as a timeout after this many frames", 1, 10_000_000))
        self.pub_status = self.create_publisher(String, "benchmark/status", reliable(10))
        self.pub_result = self.create_publisher(String, "benchmark/result", LATCHED)
        self.create_subscription(String, "benchmark/episode", self._on_episode, LATCHED)
        self.create_subscription(Odometry, "vehicle/odometry", lambda m: self._part(m.header.stamp, "odom", m), RELIABLE)
        self.create_subscription(SimEvents, "sim/events", lambda m: self._part(m.header.stamp, "events", m), RELIABLE)
        self.create_subscription(GroundTruth, "sim/ground_truth", lambda m: self._part(m.header.stamp, "gt", m), RELIABLE)
        self.create_subscription(PoseArray, "sim/npc_poses", lambda m: self._part(m.header.stamp, "npcs", m), RELIABLE)
        # The agent's command: the policy's prediction where a policy drives (an expert that
        # only advises a privileged baseline publishes the route's own command, which would
        # score the baseline's similarity as perfect), else the expert's.
        self.create_subscription(PolicyPrediction, "policy/prediction", lambda m: self._on_command(m.command, m, True), RELIABLE)
        self.create_subscription(ExpertCommand, "expert/command", lambda m: self._on_command(m.command, m, False), RELIABLE)
        self._policy_seen = False
        self._progress: dict | None = None
        self.episode: dict | None = None
        self.scorer: EpisodeScorer | None = None
        self.result: dict | None = None
        self._frames: dict[int, dict] = {}
        self._commands: dict[int, str] = {}
        self._index_at: dict[int, int] = {}
        self._start_ns = 0

    def _on_episode(self, msg: String) -> None:
        try:
            defn = safe_json.loads(msg.data)
            town, route = route_of(defn)
            start_ns = int(round(float(defn["start_time"]) * 1e9))
            safety = float(defn["safety_s"]) if defn.get("safety_s") is not None else None
            scorer = EpisodeScorer(route, safety_s=safety, town=town, endings=str(defn.get("endings", "leaderboard")))
        except (ValueError, KeyError, TypeError, IndexError, AttributeError) as exc:
            self.get_logger().error(f"episode definition refused: {type(exc).__name__}: {exc}")
            eid = None
            try:
                eid = safe_json.loads(msg.data).get("id")
            except (ValueError, AttributeError):
                pass
            self._publish_result(
                {"id": eid, "end_reason": "invalid_episode", "success": False, "end_detail": {"error": str(exc)}}
            )
            return
        self.episode, self.scorer, self.result = defn, scorer, None
        self._frames.clear()
        self._commands.clear()
        self._index_at.clear()
        self._progress = None
        self._start_ns = start_ns
        self.get_logger().info(
            f'scoring episode {defn.get("id")}: {route.length:.0f} m, "{defn.get("instruction", {}).get("text", "")}"'
        )

    def _on_command(self, command: str, msg: PolicyPrediction | ExpertCommand, from_policy: bool) -> None:
        if from_policy and not self._policy_seen:
            self._policy_seen = True
            self._commands.clear()
        if from_policy != self._policy_seen:
            return
        # an agent without a command head (ModelV1) publishes an empty one: not scored
        if command and self.scorer is not None and self.result is None:
            self._commands[ros_io.stamp_ns(msg.header.stamp)] = command
            if isinstance(msg, PolicyPrediction) and msg.has_progress:  # a memory policy's belief of where it is
                self._progress = {
                    "junctions_passed": int(msg.junctions_passed),
                    "manoeuvres": list(msg.manoeuvres),
                    "bends": int(msg.bends),
                }

    def _part(self, stamp, name: str, msg) -> None:
        if self.scorer is None or self.result is not None:
            return
        k = ros_io.stamp_ns(stamp)
        if k < self._start_ns:
            return
        f = self._frames.setdefault(k, {})
        f[name] = msg
        if {"odom", "events", "gt", "npcs"} <= f.keys():
            del self._frames[k]
            for old in [s for s in self._frames if s < k]:
                del self._frames[old]
            self._score(k, f)

    def _score(self, k: int, f: dict) -> None:
        scorer, episode = self.scorer, self.episode or {}
        if scorer is None:
            return  # no episode defined (the caller checks; this is for the reader)
        x, y, yaw, speed = ros_io.odometry_pose(f["odom"])
        events = [(e.kind, e.detail) for e in f["events"].events]
        gt = ros_io.parse_ground_truth(f["gt"])
        tl = gt.get("traffic_light", {})
        light = tl.get("state") if tl.get("present") == "1" else None
        npcs = ros_io.parse_npc_poses(f["npcs"])
        frame = round((k - self._start_ns) / 1e8)
        self._index_at[k] = scorer.monitor.index
        end = scorer.update(
            frame,
            (k - self._start_ns) * 1e-9,
            x,
            y,
            events,
            should_wait(light, x, y, yaw, npcs),
            speed=abs(speed),
            traffic_speeds=[abs(n[3]) for n in npcs],
        )
        if end is None and frame >= self.get_parameter("max_frames").value:
            scorer.finish("timeout", {"max_frames": frame})
            end = scorer.end
        if frame % max(1, self.get_parameter("status_every").value) == 0 or end is not None:
            self.pub_status.publish(
                String(
                    data=json.dumps(
                        {
                            "id": episode.get("id"),
                            "frame": frame,
                            "state": "ended" if end else "running",
                            "route_completion": round(scorer.monitor.completion, 3),
                            "infractions": len(scorer.infractions),
                            "distance_m": round(scorer.distance_m, 1),
                        }
                    )
                )
            )
        if end is not None:
            self._finish()

    def _finish(self) -> None:
        # Command similarity from the stamps where both the agent's command and the
        # route position are known (the agent's message may land after the frame).
        scorer, episode = self.scorer, self.episode or {}
        if scorer is None:
            return
        route = scorer.route
        pairs = [
            (self._commands[s], route.commands[min(i, len(route.commands) - 1)].name)
            for s, i in self._index_at.items()
            if s in self._commands
        ]
        res = {
            "id": episode.get("id"),
            **scorer.result(),
            "command_similarity": round(sum(a == b for a, b in pairs) / len(pairs), 4) if pairs else None,
            "instruction": episode.get("instruction", {}),
        }
        if self._progress is not None:
            res["agent_progress"] = self._progress
        self._publish_result(res)

    def _publish_result(self, res: dict) -> None:
        self.result = res
        self.pub_result.publish(String(data=json.dumps(res)))
        self.get_logger().info(
            f"episode {res.get('id')}: {res['end_reason']}"
            + (
                f", route completion {res['route_completion']:.2f}, driving score {res['driving_score']:.2f}"
                if "driving_score" in res
                else ""
            )
        )


def main(args=None) -> None:
    run_node(BenchmarkNode, "benchmark", (ValueError,), args)


if __name__ == "__main__":
    main()
