"""Towns: determinism, validity of the lane graph and of building placement."""

from __future__ import annotations

import numpy as np
import pytest

from sdv_sim.ground import G_DRIVEWAY, G_ROAD, G_SIDEWALK, G_TERRAIN, G_WHITE, G_YELLOW, GroundMap
from sdv_sim.town import COLORS, SIZES, TEXTURES, TYPES
from sdv_sim.town_generator import FAMILIES, generate_town

SEEDS = [0, 1, 7, 123]


def _signature(t):
    return (
        [(n.x, n.y, n.kind, n.arms, n.control) for n in t.nodes],
        [(b.description, b.footprint) for b in t.buildings],
        np.concatenate([l.points for l in t.lanes]).round(6).tobytes(),
        [(s.kind, s.value, s.position) for s in t.signs],
    )


@pytest.mark.parametrize("family", list(FAMILIES))
def test_town_is_pure_function_of_family_and_seed(family):
    assert _signature(generate_town(family, 5)) == _signature(generate_town(family, 5))
    assert _signature(generate_town(family, 5)) != _signature(generate_town(family, 6))


def test_bad_family_and_seed_name_the_choices():
    with pytest.raises(ValueError, match="dense, sparse"):
        generate_town("town99", 0)
    for bad in (-1, 1.5, "3", True):
        with pytest.raises(ValueError, match="non-negative integer"):
            generate_town("dense", bad)


@pytest.mark.parametrize("family", list(FAMILIES))
@pytest.mark.parametrize("seed", SEEDS)
def test_lane_graph_connected_and_every_junction_reachable(family, seed):
    t = generate_town(family, seed)

    # Strong connectivity: from lane 0 every lane is reachable, and lane 0 from every lane.
    def reach(start, forward=True):
        seen, stack = {start}, [start]
        while stack:
            lane = t.lanes[stack.pop()]
            for m in lane.successors if forward else lane.predecessors:
                if m not in seen:
                    seen.add(m)
                    stack.append(m)
        return seen

    assert len(reach(0)) == len(t.lanes)
    assert len(reach(0, forward=False)) == len(t.lanes)
    for lane in t.lanes:
        assert lane.successors, f"lane {lane.id} is a dead end"
        assert np.all(np.hypot(*np.diff(lane.points, axis=0).T) < 0.6)
    reached_nodes = {t.lanes[l].node for l in reach(0) if t.lanes[l].kind == "connector"}
    assert reached_nodes == {n.id for n in t.nodes}
    kinds = {len(n.arms) for n in t.nodes if n.kind == "junction"}
    assert kinds <= {3, 4} and kinds


@pytest.mark.parametrize("family", list(FAMILIES))
@pytest.mark.parametrize("seed", SEEDS)
def test_no_building_on_road_or_sidewalk(family, seed):
    t = generate_town(family, seed)
    g = GroundMap(t)
    assert len(t.buildings) >= 15
    for b in t.buildings:
        for rect in b.obstacles:
            x0, y0, x1, y1 = rect
            xs, ys = np.meshgrid(np.linspace(x0, x1, 9), np.linspace(y0, y1, 9))
            codes = g.sample(np.stack([xs.ravel(), ys.ravel()], 1))
            assert set(codes.tolist()) <= {G_TERRAIN, G_DRIVEWAY}, (b.description, rect)
        assert b.size in SIZES and b.color in COLORS and b.texture in TEXTURES and b.type in TYPES
    for a in t.buildings:
        for b in t.buildings:
            if a.id < b.id:
                fa, fb = a.obstacles[0], b.obstacles[0]
                assert fa[2] <= fb[0] or fb[2] <= fa[0] or fa[3] <= fb[1] or fb[3] <= fa[1]


def test_families_differ_like_town02_and_town01():
    dense = [generate_town("dense", s) for s in SEEDS]
    sparse = [generate_town("sparse", s) for s in SEEDS]

    def mean_road(ts):
        return np.mean([r.length for t in ts for r in t.roads])

    def frac_t(ts):
        j = [n for t in ts for n in t.nodes if n.kind == "junction"]
        return np.mean([len(n.arms) == 3 for n in j])

    def per_km(ts):
        return np.mean([len(t.buildings) / (sum(r.length for r in t.roads) / 1000) for t in ts])

    assert mean_road(sparse) > 1.5 * mean_road(dense)
    assert frac_t(sparse) > frac_t(dense)
    assert per_km(dense) > per_km(sparse)
    assert any(b.driveway for t in sparse for b in t.buildings)


def test_connector_turns_follow_geometry():
    t = generate_town("dense", 0)
    four = next(n for n in t.nodes if len(n.arms) == 4)
    for lane in t.lanes:
        if lane.kind != "connector" or lane.node != four.id:
            continue
        h = lane.headings()
        dyaw = np.degrees((h[-1] - h[0] + np.pi) % (2 * np.pi) - np.pi)
        expect = "STRAIGHT" if abs(dyaw) < 35 else ("LEFT" if dyaw > 0 else "RIGHT")
        assert lane.turn == expect
    turns = sorted(t.lanes[c].turn for l in t.lanes if l.kind == "road" and l.node == four.id for c in l.successors)
    assert turns.count("LEFT") == turns.count("RIGHT") == turns.count("STRAIGHT") == 4


def test_ground_has_markings_and_traffic_control():
    for fam in FAMILIES:
        t = generate_town(fam, 1)
        g = GroundMap(t)
        codes = set(np.unique(g.raster).tolist())
        assert {G_ROAD, G_WHITE, G_YELLOW, G_SIDEWALK, G_TERRAIN} <= codes
        assert t.lights or any(s.kind == "stop" for s in t.signs)
        assert any(s.kind == "speed_limit" for s in t.signs)
