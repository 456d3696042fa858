"""The lamp reader: its outputs and cue, a frozen reader stays frozen inside a training
policy, its checkpoint refusals, sdv-train-lamp end to end on the sample bags (with
resume), and a policy started from one without a lamp behaving exactly as that one until
it is trained (the new inputs start at zero weight)."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch

from sdv_control.policy.network import checkpoint as ckpt
from sdv_control.policy.network.model import ModelV2, PolicyConfig
from sdv_control.policy.readers.lamp import CUE_DIM, LampReader, cue, load, save

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SAMPLE = os.path.join(ROOT, "bags", "sample")
TINY = dict(layers=(1, 1), widths=(8, 16), stem_width=8, vision_dim=32)


def test_reader_outputs_and_cue():
    torch.manual_seed(0)
    r = LampReader().eval()
    out = r(torch.rand(3, 4, 88, 200) - 0.5)
    assert out["present_logit"].shape == (3,) and out["state_logits"].shape == (3, 3) and out["distance"].shape == (3,)
    q = cue(out)
    assert q.shape == (3, CUE_DIM)
    p = q[:, 0]
    # the state probabilities are scaled by the presence: they sum to it
    assert torch.allclose(q[:, 1:4].sum(1), p, atol=1e-6)
    # a sure "no light" reads as zeros whatever the other outputs say
    none = cue({"present_logit": torch.full((1,), -50.0), "state_logits": torch.randn(1, 3), "distance": torch.ones(1)})
    assert torch.allclose(none, torch.zeros(1, CUE_DIM), atol=1e-6)
    # the reader looks at the top rows only: what lies below them cannot change it
    x = torch.rand(1, 4, 88, 200) - 0.5
    y = x.clone()
    y[:, :, r.cfg.rows :] = 0.3
    assert torch.equal(r(x)["state_logits"], r(y)["state_logits"])


def test_a_frozen_reader_stays_frozen_while_the_policy_trains():
    torch.manual_seed(0)
    model = ModelV2(PolicyConfig(**TINY, conditioning="memory", lamp=True))
    assert model.light is None and model.lamp is not None
    model.lamp.freeze()
    before = {k: v.clone() for k, v in model.lamp.state_dict().items()}
    model.train()
    assert not model.lamp.training  # batch-norm statistics are not updated either
    opt = torch.optim.SGD([p for p in model.parameters() if p.requires_grad], lr=0.1)
    out = model(torch.rand(4, 4, 88, 200) - 0.5, torch.ones(4), (torch.randn(4, 128), torch.zeros(4, 17), None))
    (out["target_speed"].sum() + out["steer"].sum()).backward()
    opt.step()
    for k, v in model.lamp.state_dict().items():
        assert torch.equal(v, before[k]), k
    # the light head answers from the reader
    ref = model.lamp(torch.zeros(1, 4, 88, 200))
    model.eval()
    o = model(torch.zeros(1, 4, 88, 200), torch.ones(1), (torch.zeros(1, 128), torch.zeros(1, 17), None))
    assert torch.allclose(o["light_state_logits"], ref["state_logits"]) and "light_distance_m" in o


def test_checkpoint_refusals(tmp_path):
    r = LampReader()
    save(str(tmp_path / "lamp.pt"), r, {"training": {"command": "test"}})
    back, extra = load(str(tmp_path / "lamp.pt"))
    assert extra["training"]["command"] == "test"
    for k, v in r.state_dict().items():
        assert torch.equal(v, back.state_dict()[k])
    policy = tmp_path / "policy.pt"
    ckpt.save(str(policy), ModelV2(PolicyConfig(**TINY)), "enc", {})
    with pytest.raises(ValueError, match="not a lamp reader"):
        load(str(policy))
    with pytest.raises(ValueError, match="no lamp-reader checkpoint"):
        load(str(tmp_path / "missing.pt"))
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a readable checkpoint"):
        load(str(tmp_path / "junk.pt"))


def test_train_lamp_cli_runs_and_resumes(tmp_path):
    from sdv_control.policy.training.lamp import evaluate, main

    out = tmp_path / "lamp"
    base = ["--data", SAMPLE, "--val-data", SAMPLE, "--out", str(out), "--batch", "8", "--samples", "32"]
    base += ["--eval-every", "16", "--threads", "1", "--val-stride", "8"]
    # the sample bags are of the train split: as validation they are read as split val, so empty
    assert main(base) == 0
    last = torch.load(out / "last.pt", weights_only=True)
    assert last["extra"]["step"] == 4 and len(last["extra"]["history"]) == 2
    assert os.path.exists(out / "best.pt")
    assert main(base + ["--resume"]) == 0
    assert torch.load(out / "last.pt", weights_only=True)["extra"]["step"] == 4
    assert main([*base, "--samples", "64", "--resume"]) == 2
    # the evaluation scores every lit frame per distance bin
    from sdv_control.policy.training.lamp import _frames
    from sdv_data.dataset import BagDataset

    ds = BagDataset(SAMPLE)
    f = _frames(ds)
    res = evaluate(load(str(out / "best.pt"))[0], ds, f, stride=4)
    assert res["frames"] == len(np.arange(0, len(f["ep"]), 4))
    assert sum(b["frames"] for b in res["bins"].values()) <= int(f["present"][::4].sum())
    assert 0.0 <= res["present_acc"] <= 1.0
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["--data", str(empty), "--val-data", "", "--out", str(tmp_path / "r2")]) == 2


def trained_adjust_params():
    return ModelV2(PolicyConfig.preset("resnet10s", conditioning="memory", lamp=True)).light_adjust.parameters()


def test_a_policy_given_a_lamp_starts_as_the_policy_it_came_from(tmp_path):
    """--init from a policy without the lamp: every old weight is taken, the layers that
    read the cue get zero weights on it, so before any step the controls are the old ones;
    the training CLI builds such a policy and records the reader it froze."""
    from sdv_control.policy.training.policy import main, weights_to_take

    torch.manual_seed(0)
    old = ModelV2(PolicyConfig.preset("resnet10s", conditioning="memory")).eval()
    new = ModelV2(PolicyConfig.preset("resnet10s", conditioning="memory", lamp=True))
    taken = weights_to_take(new.state_dict(), old.state_dict())
    grown = [k for k in taken if taken[k].shape != old.state_dict()[k].shape]
    assert sorted({k.split(".")[0] for k in grown}) == ["branches", "target_speed"]
    new.load_state_dict(taken, strict=False)
    new.eval()
    x, sp, cond = torch.rand(2, 4, 88, 200) - 0.5, torch.tensor([0.0, 5.0]), (torch.randn(2, 128), torch.rand(2, 17), None)
    with torch.no_grad():
        a, b = old(x, sp, cond), new(x, sp, cond)
    for k in ("steer", "throttle", "brake", "target_speed"):
        assert torch.allclose(a[k], b[k], atol=1e-5), k

    ckpt.save(str(tmp_path / "old.pt"), old, "enc", {})
    save(str(tmp_path / "lamp.pt"), LampReader(), {"training": {"command": "sdv-train-lamp test"}})
    out = tmp_path / "run"
    args = ["--data", SAMPLE, "--val-data", "", "--seen-val-data", "", "--out", str(out), "--batch", "8"]
    args += ["--samples", "8", "--eval-every", "8", "--threads", "1", "--conditioning", "memory"]
    assert main([*args, "--init", str(tmp_path / "old.pt"), "--lamp", str(tmp_path / "lamp.pt"), "--fresh-lr-factor", "10"]) == 0
    groups = ckpt.read(str(out / "last.pt"))["extra"]["optimizer"]["param_groups"]
    assert len(groups) == 2 and groups[1]["max_lr"] == pytest.approx(10 * groups[0]["max_lr"])
    # the fast group is the light adjustment alone (the frozen reader is in no group)
    assert len(groups[1]["params"]) == len(list(trained_adjust_params()))
    trained, info = ckpt.load(str(out / "last.pt"))
    assert trained.cfg.lamp and info["extra"]["training"]["lamp"]["checkpoint"] == str(tmp_path / "lamp.pt")
    reader = load(str(tmp_path / "lamp.pt"))[0].state_dict()
    for k, v in reader.items():  # the reader was frozen: unchanged by the step
        if not k.endswith("num_batches_tracked"):
            assert torch.equal(trained.lamp.state_dict()[k], v), k
    assert main([*args, "--out", str(tmp_path / "r2"), "--lamp", str(tmp_path / "old.pt")]) == 2


def test_saliency_of_a_lamp_policys_light_head_is_the_readers_map(tmp_path):
    from sdv_control.policy.network.saliency import grad_cam, main

    torch.manual_seed(0)
    model = ModelV2(PolicyConfig(**TINY, conditioning="memory", lamp=True))
    model.lamp.freeze()  # frozen weights still give a map
    cam, label = grad_cam(
        model, torch.rand(1, 4, 88, 200) - 0.5, torch.ones(1), (torch.zeros(1, 128), torch.zeros(1, 17), None), "light"
    )
    assert cam.shape == (88, 200) and label in ("red", "yellow", "green")
    assert np.all(cam[model.lamp.cfg.rows :] == 0)  # the reader never looks below its rows
    path = tmp_path / "p.pt"
    ckpt.save(str(path), ModelV2(PolicyConfig(**TINY, conditioning="memory", lamp=True)), "enc-test", {})
    args = ["--checkpoint", str(path), "--bag", SAMPLE, "--frames", "2", "--heads", "light", "--out", str(tmp_path / "s")]
    assert main(args) == 0
    assert (tmp_path / "s" / "saliency_light.png").stat().st_size > 0


def test_the_light_adjustment_is_silent_without_a_light_and_never_reads_the_speed():
    """The adjustment is scaled by the reader's P(present) and reads the cue alone: no light,
    no change to the target speed (a car standing far from any light must not learn to
    stay standing), and the same cue gives the same adjustment at any speed."""
    torch.manual_seed(0)
    model = ModelV2(PolicyConfig(**TINY, conditioning="memory", lamp=True)).eval()
    torch.nn.init.normal_(model.light_adjust[-1].weight)
    torch.nn.init.constant_(model.light_adjust[-1].bias, 3.0)
    x, cond = torch.rand(2, 4, 88, 200) - 0.5, (torch.randn(2, 128), torch.rand(2, 17), None)

    def target(speed, present_bias):
        with torch.no_grad():
            model.lamp.head[-1].bias[0] = present_bias
            return model(x, torch.full((2,), speed), cond)["target_speed"]

    adjust, model.light_adjust = model.light_adjust, None
    plain = {s: target(s, -60.0) for s in (0.0, 6.0)}
    model.light_adjust = adjust
    for s in (0.0, 6.0):
        assert torch.allclose(target(s, -60.0), plain[s], atol=1e-6)  # no light: silent
    model.light_adjust = None
    lit_plain = target(0.0, 60.0)
    model.light_adjust = adjust
    assert not torch.allclose(target(0.0, 60.0), lit_plain)  # a light: it speaks
    assert torch.allclose(target(0.0, 60.0), target(6.0, 60.0))  # and says the same at any speed
