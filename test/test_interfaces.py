"""The graph's message packages (interfaces/): built into this environment from their
current sources, importable, and what the nodes put on the wire."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "interfaces"))
import build as interfaces_build  # noqa: E402

sys.path.pop(0)


def test_the_built_interfaces_are_the_sources_in_the_tree():
    """A .msg changed without a rebuild would leave the nodes on the old message: the stamp
    `./run.sh` writes after a build names each package's source hash."""
    prefix = Path(sys.prefix)
    stamps = interfaces_build.read_stamp(prefix)
    for name in interfaces_build.PACKAGES:
        if name == "tf2_msgs" and name not in stamps:
            assert importlib.util.find_spec("tf2_msgs") is not None  # a ROS install's own
            continue
        assert stamps.get(name) == interfaces_build.source_hash(ROOT / "interfaces" / name), f"{name}: run ./run.sh"
    # and a second build is a no-op that says nothing
    r = subprocess.run([sys.executable, str(ROOT / "interfaces" / "build.py")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout == "", r.stdout + r.stderr


def test_every_message_file_is_generated_and_round_trips_through_cdr():
    from rclpy.serialization import deserialize_message, serialize_message
    from sdv_interfaces import msg as sdv_msg

    files = sorted((ROOT / "interfaces" / "sdv_interfaces" / "msg").glob("*.msg"))
    cmake = (ROOT / "interfaces" / "sdv_interfaces" / "CMakeLists.txt").read_text()
    assert files and all(f'"msg/{f.name}"' in cmake for f in files)  # every file is built
    for f in files:
        cls = getattr(sdv_msg, f.stem)
        assert type(deserialize_message(serialize_message(cls()), cls)) is cls
    p = sdv_msg.PolicyPrediction(command="LEFT", command_names=["LEFT"], command_probs=[0.75])
    p.verdicts = [sdv_msg.RuleVerdict(rule="red_light", distance_m=12.5, reason="red ahead")]
    q = deserialize_message(serialize_message(p), sdv_msg.PolicyPrediction)
    assert q.command == "LEFT" and list(q.command_probs) == [0.75] and q.verdicts[0].distance_m == 12.5


def test_the_policy_prediction_reads_back_with_the_topic_key_names():
    import math

    from sdv_control.policy.rules.evidence import Verdict
    from sdv_control.policy.runtime.prediction_msg import prediction_dict, prediction_msg
    from sdv_control.policy.runtime.runner import PolicyOutput
    from sdv_sim import ros_io

    out = PolicyOutput(
        0.1,
        0.4,
        0.0,
        command="LEFT",
        command_probs={"LEFT": 0.9, "RIGHT": 0.1},
        light_probs={"red": 0.2},
        progress={"junctions_passed": 1, "turns_made": 0, "step": 1, "in_junction": True, "manoeuvres": ["L"], "bends": 2},
        verdicts=(
            Verdict("red_light", distance_m=7.5, reason="red"),
            Verdict("lane_guard", distance_m=0.8, steer_added=0.05, reason="exit"),
            Verdict("stop_sign"),  # not acting: not on the wire
        ),
        governing="red_light",
    )
    d = prediction_dict(prediction_msg(out, ros_io.stamp_of(2.0), instruction_seq=3))
    close = lambda a, b: math.isclose(a, b, rel_tol=1e-6)  # noqa: E731 - float32 on the wire
    assert d["command"] == "LEFT" and close(d["p_LEFT"], 0.9) and close(d["p_light_red"], 0.2) and d["instruction_seq"] == 3
    assert d["red_light_m"] == 7.5 and d["red_light_reason"] == "red" and "stop_sign_m" not in d
    assert close(d["lane_clearance_m"], 0.8) and close(d["steer_added"], 0.05)
    assert d["junctions_passed"] == 1 and d["manoeuvres"] == ["L"] and d["in_junction"] is True and d["bends"] == 2
    assert d["governing"] == "red_light" and "light_distance_m" not in d and "landmark_evidence" not in d


def _legacy_ground_truth(obs):
    """sim/ground_truth as town_sim published it before GroundTruth (a DiagnosticArray of
    strings), kept here to check the typed message reads back the same."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    kv = lambda **kw: [KeyValue(key=k, value=str(v)) for k, v in kw.items()]  # noqa: E731
    tl, sl, ss = obs.traffic_light, obs.speed_limit_sign, obs.stop_sign
    m = DiagnosticArray()
    m.status = [
        DiagnosticStatus(
            name="traffic_light",
            values=kv(
                present=int(tl is not None),
                id=tl.id if tl else -1,
                state=tl.state if tl else "none",
                distance_m=f"{tl.distance_m:.2f}" if tl else "nan",
            ),
        ),
        DiagnosticStatus(
            name="speed_limit",
            values=kv(
                in_force_kmh=obs.speed_limit_kmh,
                sign_present=int(sl is not None),
                sign_value_kmh=sl.value if sl else 0,
                sign_distance_m=f"{sl.distance_m:.2f}" if sl else "nan",
            ),
        ),
        DiagnosticStatus(
            name="stop_sign",
            values=kv(present=int(ss is not None), id=ss.id if ss else -1, distance_m=f"{ss.distance_m:.2f}" if ss else "nan"),
        ),
        DiagnosticStatus(name="lane", values=kv(lane_id=obs.lane_id if obs.lane_id is not None else -1)),
        DiagnosticStatus(
            name="visible_buildings",
            values=[
                KeyValue(key=str(v.id), value=f"{v.description};{v.pixels};{v.distance_m:.2f}") for v in obs.visible_buildings
            ],
        ),
    ]
    return m


def test_the_typed_ground_truth_reads_back_as_the_diagnostic_array_did():
    """Every reader of sim/ground_truth (the expert, the benchmark, the dataset's labels)
    sees the same strings from a GroundTruth as from the DiagnosticArray it replaced (and
    that older bags carry), over a real drive past lights, signs and buildings; distances
    may differ in the last of their two decimals (float32 on the wire)."""
    import math

    from sdv_sim import ros_io
    from sdv_sim.camera import CameraConfig
    from sdv_sim.sim_env import EpisodeConfig, SimConfig, TownEnv

    env = TownEnv(SimConfig(camera=CameraConfig(width=64, height=32)))
    seen = {"light": 0, "sign": 0, "building": 0}
    try:
        for k in range(1200):
            if k % 150 == 0:  # a new spawn every 15 s: lights, signs and buildings all come by
                obs, _ = env.reset(options=EpisodeConfig("dense", 1100, k // 150, "clear_noon", 0, None))
            old = ros_io.parse_ground_truth(_legacy_ground_truth(obs))
            new = ros_io.parse_ground_truth(ros_io.ground_truth_msg(obs, ros_io.stamp_of(k * 0.1)))
            assert old.keys() == new.keys()
            for group in old:
                assert old[group].keys() == new[group].keys(), group
                for key, a in old[group].items():
                    b = new[group][key]
                    if group == "visible_buildings":
                        (da, pa, xa), (db, pb, xb) = a.rsplit(";", 2), b.rsplit(";", 2)
                        assert (da, pa) == (db, pb) and abs(float(xa) - float(xb)) <= 0.011
                    elif key.endswith("distance_m") and a != "nan":
                        assert abs(float(a) - float(b)) <= 0.011, (group, key, a, b)
                    else:
                        assert a == b, (group, key, a, b)
            seen["light"] += old["traffic_light"]["present"] == "1"
            seen["sign"] += old["speed_limit"]["sign_present"] == "1" or old["stop_sign"]["present"] == "1"
            seen["building"] += bool(old["visible_buildings"])
            obs, *_ = env.step(0.0, 0.35, 0.0)
            assert math.isfinite(obs.x)
    finally:
        env.close()
    assert all(n > 0 for n in seen.values()), seen  # the comparison met every kind of label
