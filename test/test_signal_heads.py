"""Signal heads as rendered: each light has a near and a far head, and the lit lamp sits in
its own slot (red on top, green at the bottom), so the state reads from position as well as
colour at a few pixels. Before, every lit lamp was drawn in the bottom slot."""

from __future__ import annotations

import math

import numpy as np

from sdv_sim.camera import CameraConfig
from sdv_sim.infractions import StaticObstacles
from sdv_sim.scene import TownScene
from sdv_sim.town_generator import generate_town
from sdv_sim.weather import get_weather


def test_every_light_has_a_far_head_and_both_poles_are_obstacles():
    town = generate_town("sparse", 1100)
    assert town.lights
    labels = [name for _, name in StaticObstacles(town).rects if name.startswith("traffic_light")]
    assert len(labels) == 2 * len(town.lights)
    for lt in town.lights:
        (nx, ny), (fx_, fy_) = lt.poles
        ahead = (fx_ - nx) * -lt.facing[0] + (fy_ - ny) * -lt.facing[1]
        assert 10.0 < ahead < 14.0  # across the junction from the near pole


def test_the_lit_lamp_is_drawn_in_its_own_slot_at_the_stop_line():
    town = generate_town("dense", 1100)
    lt = town.lights[0]
    scene = TownScene(town, CameraConfig(width=400, height=176))
    try:
        yaw = math.atan2(-lt.facing[1], -lt.facing[0])
        x, y = lt.stop_line[0] + lt.facing[0] * 2.0, lt.stop_line[1] + lt.facing[1] * 2.0
        rows = {}
        for state, channel in (("red", 0), ("green", 1)):
            scene.set_light_states([state] * len(town.lights))
            rgb = scene.render(x, y, yaw, get_weather("clear_noon"))[0].astype(int)
            others = np.delete(rgb, channel, axis=2).max(axis=2)
            lit = rgb[..., channel] - others > 60  # a lit lamp is saturated in its colour
            lit[:, : rgb.shape[1] // 2] = False  # the far head stands right of centre
            assert lit.sum() >= 2, state
            rows[state] = float(np.nonzero(lit)[0].mean())
        assert rows["red"] < rows["green"] - 2.0  # red drawn higher in the image
    finally:
        scene.close()
