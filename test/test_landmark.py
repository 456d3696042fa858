"""The landmark reader: descriptions read from instruction steps, rendered labels that
agree with the town, the description score, the evidence of an approach, the counted
decision of a building step, sdv-train-landmark end to end (with resume and refusals),
and the memory policy's `landmarks` decision mode."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from sdv_control.policy.readers.landmark import (
    ATTRIBUTES,
    CHANNELS,
    LandmarkEvidence,
    LandmarkReader,
    attributes_of,
    description_score,
    description_scores,
    load,
    parse_description,
    save,
)
from sdv_control.policy.rules.progress import JunctionPassed as J
from sdv_control.policy.rules.progress import counted_decision
from sdv_control.policy.training.landmark_data import cell_labels, load_shards, render_town
from sdv_control.policy.training.landmark_data import main as data_main
from sdv_language.plan import instruction_plan


def test_descriptions_are_read_from_the_generators_words():
    assert parse_description("turn right at the small blue gallery house") == "small blue gallery house"
    assert parse_description("from the big red building, make a left") == "big red building"
    assert parse_description("take a left at the gas station") == "gas station"
    assert parse_description("turn left at the next junction") is None
    assert attributes_of("tall grey glassed building") == {
        "size": "tall",
        "color": "grey",
        "texture": "glassed",
        "type": "building",
    }
    assert attributes_of("small red garage")["texture"] == "plain"
    assert attributes_of("gas station") == {"type": "gas station"}
    with pytest.raises(ValueError, match="colour|color"):
        attributes_of("small purple house")


def test_rendered_labels_agree_with_the_town(tmp_path):
    path, n = render_town("dense", 3, 1, 200, 88, str(tmp_path))
    assert n > 10
    d = load_shards([str(tmp_path)])
    assert d["rgb"].shape == (n, 88, 200, 3) and d["cells"].shape == (n, 11, 25, 6)
    c = d["cells"]
    bld = c[..., 0] == 1
    assert bld.any() and (c[..., 0] == 0).any()
    assert (c[..., 2:][bld] >= 0).all() and (c[..., 2:][c[..., 0] == 0] == -1).all()
    # every building cell's words are those of a building the frame lists as in view
    for i in range(n):
        words = {v["description"] for v in json.loads(d["visible"][i])}
        for y, x in zip(*np.nonzero(bld[i]), strict=False):
            a = {name: vocab[c[i, y, x, 2 + k]] for k, (name, vocab) in enumerate(ATTRIBUTES)}
            desc = " ".join(w for w in (a["size"], a["color"], a["texture"], a["type"]) if w != "plain")
            assert desc in words or a["type"] == "gas station"
    # a second call finds the shard and renders nothing
    assert render_town("dense", 3, 1, 200, 88, str(tmp_path)) == (path, n)


def test_cell_labels_majority_and_mixed_cells():
    from sdv_sim.town_generator import generate_town

    town = generate_town("dense", 0)
    node = next(n.id for n in town.nodes if n.kind == "junction")
    bid = np.full((88, 200), -1, np.int32)
    bid[:8, :8] = 0  # one whole cell of building 0
    bid[8:16, :2] = 1  # a quarter cell: mixed
    cells, visible = cell_labels(bid, town, node)
    assert cells[0, 0, 0] == 1 and cells[1, 0, 0] == -1 and cells[2, 0, 0] == 0
    assert {v["description"] for v in visible} == {town.buildings[0].description, town.buildings[1].description}


def _one_cell(description: str, junction: bool = True) -> torch.Tensor:
    """Logits of a reader sure that cell (0, 0) shows a building so described."""
    from sdv_control.policy.readers.landmark import attribute_indices, split_logits

    out = torch.full((1, CHANNELS, 11, 25), -8.0)
    parts = split_logits(out)
    parts["building"][0, 0, 0] = 8.0
    parts["junction"][0, 0, 0] = 8.0 if junction else -8.0
    for name, idx in attribute_indices(description).items():
        parts[name][0, idx, 0, 0] = 8.0
    return out


def test_the_score_is_high_only_for_the_building_the_cell_shows():
    out = _one_cell("small red roofed house")
    s = description_scores(out, ["small red roofed house", "small blue roofed house", "small red house", "big red building"])
    assert s[0, 0] > 0.9 and (s[0, 1:] < 0.01).all()
    # a building elsewhere (not at the junction ahead) does not count, unless asked
    far = _one_cell("small red roofed house", junction=False)
    assert description_score(far, "small red roofed house") < 0.01
    assert description_score(far, "small red roofed house", at_junction=False) > 0.9
    assert LandmarkReader()(torch.zeros(2, 4, 88, 200)).shape == (2, CHANNELS, 11, 25)


def test_evidence_needs_successive_frames_and_starts_again():
    e = LandmarkEvidence(window=3)
    for s in (0.9, 0.1, 0.9, 0.1):
        e.update(s)
    assert e.best < 0.7  # one frame in two does not make a sighting
    for s in (0.8, 0.9, 0.9):
        e.update(s)
    assert e.best > 0.8
    e.reset()
    assert e.best == 0.0


def test_a_building_step_turns_where_the_building_is_seen():
    plan = instruction_plan("turn left at the small red house")
    assert counted_decision(plan, [], True, True) is None  # no verdict: the network decides
    assert counted_decision(plan, [], True, True, building_here=False) == "STRAIGHT"
    assert counted_decision(plan, [J("STRAIGHT", True, True)], True, True, building_here=True) == "LEFT"
    done = [J("LEFT", True, False)]
    assert counted_decision(plan, done, True, True, building_here=True) is None  # the step is done
    two = instruction_plan("turn left at the next junction, then turn right at the small red house")
    assert counted_decision(two, [J("LEFT", True, False)], True, True, building_here=True) == "RIGHT"


def _shards(tmp_path):
    train, val = tmp_path / "train", tmp_path / "val"
    assert data_main(["--out", str(train), "--town-seeds", "5", "--families", "sparse", "--workers", "1"]) == 0
    assert data_main(["--out", str(val), "--town-seeds", "1005", "--families", "sparse", "--workers", "1"]) == 0
    return train, val


def test_train_landmark_cli_runs_resumes_and_refuses(tmp_path, capsys):
    from sdv_control.policy.training.landmark import main

    train, val = _shards(tmp_path)
    out = tmp_path / "run"
    args = ["--data", str(train), "--val-data", str(val), "--out", str(out), "--samples", "96", "--batch", "16"]
    assert main(args + ["--eval-every", "48", "--threads", "1"]) == 0
    model, extra = load(str(out / "last.pt"))
    assert extra["step"] == 6 and 0.0 < extra["threshold"] < 1.0 and (out / "best.pt").exists()
    res = extra["history"][-1]["val"]
    assert res["positives"] > 0 and 0.0 <= res["score"] <= 1.0 and "color_acc" in res
    assert main(args + ["--resume", "--threads", "1"]) == 0  # done already: resumes at the end
    assert "resumed from" in capsys.readouterr().out
    assert main(args[:-2] + ["--batch", "8", "--resume"]) == 2
    assert main(["--data", str(tmp_path / "none"), "--val-data", str(val), "--out", str(out)]) == 2
    assert "no landmark data" in capsys.readouterr().err
    assert data_main(["--out", str(train), "--families", "mountain"]) == 2
    assert data_main(["--out", str(train), "--town-seeds", "999-1000"]) == 2
    # a lamp reader, or a truncated file, is not a landmark reader
    from sdv_control.policy.readers.lamp import LampReader
    from sdv_control.policy.readers.lamp import save as save_lamp

    save_lamp(str(tmp_path / "lamp.pt"), LampReader(), {})
    with pytest.raises(ValueError, match="not a landmark reader"):
        load(str(tmp_path / "lamp.pt"))
    (tmp_path / "bad.pt").write_bytes(b"\x00" * 10)
    with pytest.raises(ValueError, match="not a readable checkpoint"):
        load(str(tmp_path / "bad.pt"))


def _landmark_runner(tmp_path):
    """A runner in decision mode `landmarks` on a tiny memory network and an untrained
    reader whose card says 0.3: (runner, network path, reader path)."""
    from test_memory import TINY

    from sdv_control.policy.network import checkpoint as ckpt
    from sdv_control.policy.network.model import ModelV2, PolicyConfig
    from sdv_control.policy.runtime.runner import PolicyRunner

    torch.manual_seed(0)
    path = tmp_path / "m.pt"
    ckpt.save(str(path), ModelV2(PolicyConfig(**TINY, conditioning="memory")), "enc-test", {})
    reader = tmp_path / "landmark.pt"
    save(str(reader), LandmarkReader(), {"threshold": 0.3})
    return PolicyRunner(str(path), agent="memory", decision="landmarks", landmark_checkpoint=str(reader)), path, reader


def test_the_landmarks_decision_reads_the_named_building(tmp_path):
    """The runner in decision mode `landmarks` scores the named building on the approach,
    publishes the evidence, and a sighting (or a T seen from its stem) turns the car where
    the count alone would not."""
    from sdv_control.policy.runtime.runner import PolicyRunner

    r, path, reader = _landmark_runner(tmp_path)
    assert r.landmark_threshold == 0.3
    rgb, seg, emb = np.zeros((88, 200, 3), np.uint8), np.zeros((88, 200), np.uint8), np.ones(128, np.float32)
    go = dict(yaw=0.0, instruction_key=1, instruction_text="turn left at the small red house")
    out = r.act(rgb, seg, 2.0, emb, "enc-test", **go)
    assert out.ok and "landmark_evidence" in out.progress and r._named_building() == "small red house"
    # not seen (yet): straight on past a crossroads; a T seen from its stem is the place; at a
    # road's corner the reader has no say (the network follows the road)
    r._evidence_at = len(r.tracker.passed)
    r.evidence.reset()
    r.evidence.update(0.0)
    for offered, verdict in (([0.9, 0.9, 0.9], False), ([0.9, 0.05, 0.05], None), ([0.9, 0.9, 0.05], True)):
        r._offered.clear()
        r._offered.append(np.array(offered, np.float32))
        assert r._landmark_verdict() is verdict
    # seen, but the left it asks for is not there (a driveway taken for a junction): no say either
    for _ in range(3):
        r.evidence.update(0.9)
    r._offered.clear()
    r._offered.append(np.array([0.05, 0.9, 0.9], np.float32))
    assert r._landmark_verdict() is None
    r._offered.clear()
    r.evidence.reset()
    for _ in range(3):  # the reader has seen it on this approach
        r.evidence.update(0.9)
    assert r._landmark_verdict() is True and r._counted(0) in ("LEFT", None)
    r.tracker.inside = True
    r.tracker._evidence = [1.0]  # a junction by the command head's account (not a bend)
    assert r._counted(0) == "LEFT"  # latched inside the junction
    # a counted instruction has no building: the reader stays out of it
    r2 = PolicyRunner(str(path), agent="memory", decision="landmarks", landmark_checkpoint=str(reader))
    out = r2.act(rgb, seg, 2.0, emb, "enc-test", yaw=0.0, instruction_key=1, instruction_text="turn left at the next junction")
    assert "landmark_evidence" not in out.progress
    with pytest.raises(ValueError, match="no landmark-reader checkpoint"):
        PolicyRunner(str(path), agent="memory", decision="landmarks", landmark_checkpoint=str(tmp_path / "none.pt"))


def test_the_reader_reads_the_whole_road_to_a_named_building(tmp_path):
    """A building step is read on every frame outside junctions, not only once the command
    head sees the junction coming (a corner building leaves the frame on the approach);
    the turns offered are still read on the approach only, and nothing inside a junction."""
    from sdv_control.policy.network.inputs import from_numpy

    r = _landmark_runner(tmp_path)[0]
    rgb, seg, emb = np.zeros((88, 200, 3), np.uint8), np.zeros((88, 200), np.uint8), np.ones(128, np.float32)
    r.act(rgb, seg, 2.0, emb, "enc-test", yaw=0.0, instruction_key=1, instruction_text="turn left at the small red house")
    x = from_numpy(rgb, seg)
    lane = {"command_logits": torch.tensor([[9.0, 0.0, 0.0, 0.0, 0.0]])}  # far from any junction
    approach = {"command_logits": torch.tensor([[0.0, 9.0, 0.0, 0.0, 0.0]])}
    reads = []
    forward = r.landmarks.forward
    r.landmarks.forward = lambda *a: reads.append(1) or forward(*a)
    r.evidence.reset()
    r._offered.clear()
    for _ in range(4):
        assert r._read_landmark(x, lane) is not None
    assert len(reads) == 4 and r.evidence.frames == 3 and not r._offered
    r._read_landmark(x, approach)
    assert len(reads) == 5 and len(r._offered) == 1
    r.tracker.inside = True
    r.tracker._evidence = [1.0]
    r._read_landmark(x, approach)
    assert len(reads) == 5 and len(r._offered) == 1  # nothing read inside the junction
    r.tracker.inside = False
    r.read_whole_road = False  # the approach only, as before
    r._read_landmark(x, lane)
    assert len(reads) == 5


def test_the_benchmark_and_the_node_share_the_default_decision():
    """sdv-benchmark names the default decision mode without importing the runner (torch)."""
    from sdv_bench import benchmark
    from sdv_control.policy.runtime.runner import DEFAULT_DECISION

    src = open(benchmark.__file__).read()
    assert f'default="{DEFAULT_DECISION}",  # sdv_control.policy.runtime.runner.DEFAULT_DECISION' in src
