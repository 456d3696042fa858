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
