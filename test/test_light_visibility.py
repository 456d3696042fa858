"""The light-visibility measurement: the governing light's near lamp projects into the frame
from 15 m before the line and out of it at the line; the far head across the junction
stays in view at the line."""

from __future__ import annotations

import math

import numpy as np

from sdv_bench.light_visibility import LAMP_Z, _heads_in_view, governing_light, project
from sdv_sim.camera import CameraConfig
from sdv_sim.town_generator import generate_town


def test_a_point_straight_ahead_at_eye_height_projects_to_the_image_centre_column():
    cam = CameraConfig(width=200, height=88, pitch_deg=0.0)
    eye, fwd, _ = cam.pose_world(10.0, 5.0, math.pi / 2)
    u, v, z = project(cam, 10.0, 5.0, math.pi / 2, eye + 20.0 * fwd)
    assert abs(u - 100) < 1e-6 and abs(v - 44) < 1e-6 and abs(z - 20.0) < 1e-6
    assert project(cam, 10.0, 5.0, math.pi / 2, eye - 5.0 * fwd) is None  # behind


def test_the_governing_lamp_is_in_view_on_the_approach_and_out_of_it_at_the_line():
    town = generate_town("dense", 1000)
    cam = CameraConfig(width=200, height=88)
    lt = town.lights[0]
    yaw = math.atan2(-lt.facing[1], -lt.facing[0])  # driving towards the light's face
    seen = {}
    for before in (15.0, 1.0):
        x, y = lt.stop_line[0] + lt.facing[0] * before, lt.stop_line[1] + lt.facing[1] * before
        assert governing_light(town, x, y, yaw, before) is lt
        lamp = np.array([lt.position[0] + lt.facing[0] * 0.21, lt.position[1] + lt.facing[1] * 0.21, LAMP_Z])
        p = project(cam, x, y, yaw, lamp)
        seen[before] = p is not None and 0 <= p[0] < cam.width and 0 <= p[1] < cam.height
    assert seen == {15.0: True, 1.0: False}


def test_the_far_head_is_in_view_where_the_car_waits_at_the_line():
    town = generate_town("dense", 1000)
    cam = CameraConfig(width=200, height=88)
    fx = cam.intrinsics()[0]
    for lt in town.lights:
        assert lt.far_position is not None
        yaw = math.atan2(-lt.facing[1], -lt.facing[0])
        x, y = lt.stop_line[0] + lt.facing[0] * 1.0, lt.stop_line[1] + lt.facing[1] * 1.0
        (near, far, either), (_, far_px, _) = _heads_in_view(cam, fx, x, y, yaw, lt)
        assert (near, far, either) == (False, True, True)
        assert 1.5 < far_px < 4.0  # a few pixels at 200x88, 11-14 m away


def test_the_light_head_is_scored_on_every_lit_frame_of_the_sample_bags():
    from sdv_bench.light_visibility import light_head_accuracy
    from sdv_data.dataset import BagDataset

    table = light_head_accuracy("sdv_control/policy/checkpoints/memory.pt", ["bags/sample"], stride=1)
    expected = 0
    for ep in BagDataset(["bags/sample"]).episodes:
        d = np.asarray(ep.arrays["tl_distance"])[np.asarray(ep.arrays["tl_present"]) == 1]
        expected += int(np.sum(d < 25.0))
    assert sum(row["frames"] for key, row in table.items() if key.endswith(" m")) == expected > 0
    assert all(0.0 <= row["state_accuracy"] <= 1.0 for row in table.values() if row["frames"])


def test_the_colour_rule_reads_the_lit_lamp_inside_the_light_mask():
    from sdv_bench.light_visibility import lamp_colour_state

    rgb = np.full((8, 8, 3), 40, np.uint8)
    mask = np.zeros((8, 8), bool)
    mask[2:5, 3] = True
    assert lamp_colour_state(rgb, mask) == 1  # nothing lit: red
    rgb[4, 3] = (30, 150, 50)  # a green lamp in the mask
    rgb[0, 0] = (150, 20, 20)  # red outside the mask is not counted
    assert lamp_colour_state(rgb, mask) == 3
    rgb[2, 3] = rgb[3, 3] = (150, 24, 18)
    assert lamp_colour_state(rgb, mask) == 1


def test_the_colour_test_refuses_an_unknown_mask():
    import pytest

    from sdv_bench.light_visibility import colour_test_accuracy

    with pytest.raises(ValueError, match="choose one of light, traffic_control, predicted"):
        colour_test_accuracy(["bags/sample"], mask="lamps")


def test_a_linear_probe_on_frozen_features_is_fitted_and_scored_per_distance():
    from sdv_bench.light_visibility import linear_probe_accuracy

    out = linear_probe_accuracy("sdv_control/policy/checkpoints/memory.pt", ["bags/sample"], ["bags/sample"], steps=300)
    assert out["fitted_frames"] > 0
    assert out["accuracy_on_fitted_frames"] > 0.8  # on the frames it was fitted to, it separates them
    assert sum(out[k]["frames"] for k in out if k.endswith(" m")) > 0


def test_a_lamp_reader_and_a_lamp_policy_are_scored_on_every_lit_frame(tmp_path):
    import torch

    from sdv_bench.light_visibility import lamp_accuracy, light_head_accuracy
    from sdv_control.policy.network import checkpoint as ckpt
    from sdv_control.policy.network.model import ModelV2, PolicyConfig
    from sdv_control.policy.readers.lamp import LampReader, save

    torch.manual_seed(0)
    save(str(tmp_path / "lamp.pt"), LampReader(), {})
    by_reader = lamp_accuracy(str(tmp_path / "lamp.pt"), ["bags/sample"], stride=3)
    model = ModelV2(PolicyConfig(layers=(1, 1), widths=(8, 16), stem_width=8, vision_dim=32, lamp=True))
    model.lamp.load_state_dict(torch.load(tmp_path / "lamp.pt", weights_only=True)["state_dict"])
    ckpt.save(str(tmp_path / "policy.pt"), model, "enc", {})
    by_policy = light_head_accuracy(str(tmp_path / "policy.pt"), ["bags/sample"], stride=3)
    assert by_reader == by_policy  # a lamp policy's light head is its reader
    assert sum(row["frames"] for key, row in by_reader.items() if key.endswith(" m")) > 0


def test_the_target_speed_is_tabled_per_light_state_and_distance(tmp_path):
    import torch

    from sdv_bench.light_visibility import SPEED_ROWS, target_speed_by_light
    from sdv_control.policy.network import checkpoint as ckpt
    from sdv_control.policy.network.model import ModelV2, PolicyConfig

    torch.manual_seed(0)
    tiny = dict(layers=(1, 1), widths=(8, 16), stem_width=8, vision_dim=32, conditioning="memory", lamp=True)
    ckpt.save(str(tmp_path / "p.pt"), ModelV2(PolicyConfig(**tiny)), "enc", {})
    table = target_speed_by_light(str(tmp_path / "p.pt"), ["bags/sample"], per_row=20)
    assert table and set(table) <= {row[0] for row in SPEED_ROWS}
    for row in table.values():
        assert 0 < row["frames"] <= 20 and row["policy_target"] >= 0.0 and row["expert_target"] >= 0.0
    assert table["no light in range, moving"]["speed"] > 1.0
