"""The drivers the in-process closed loop and the benchmark's scorers know, behind one
`Agent` interface (gymnasium-style: reset for an episode, act on an observation):
the expert (the route planner and PID, privileged), and any learned policy through its
runner (ModelV2 and the baselines, the memory policy, ModelV1), fed the way the graph
feeds it: the segmenter's prediction of the camera frame (or the ground truth) and the
instruction encoder's embedding of the words.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

Control = tuple[float, float, float]


class Agent(Protocol):
    name: str
    last: Any  # the agent's own account of its latest frame (a PolicyOutput), or None

    def reset(self, env: Any, spec: Any, route: Any, instruction: str) -> None:
        """A new episode in `env`, driving `route` on the words `instruction`."""

    def act(self, obs: Any) -> tuple[Control, str | None]:
        """(steer, throttle, brake) for this observation, and the command it drives by."""


class ExpertAgent:
    name = "expert"
    last = None

    def reset(self, env: Any, spec: Any, route: Any, instruction: str) -> None:
        from sdv_control.expert import Expert
        from sdv_control.noise import SteeringNoise

        self.expert = Expert(
            env.town, route, "normal", SteeringNoise(np.random.default_rng(0), enabled=False), env.config.dt, env.config.vehicle
        )

    def act(self, obs: Any) -> tuple[Control, str | None]:
        from sdv_control.drive import world_view

        out = self.expert.step(world_view(obs))
        return out.executed, out.command.name


class PolicyAgent:
    """A learned policy as the graph runs it: `config` is the runner's (RunnerConfig), `seg`
    `pred` (the shipped segmenter on the camera frame) or `gt` (the simulator's classes)."""

    name = "policy"

    def __init__(self, config: Any, seg: str = "pred"):
        from sdv_control.policy.runtime.frame import GUIDANCE
        from sdv_control.policy.runtime.runner import make_runner
        from sdv_language.classifier import DEFAULT_CHECKPOINT as ENC
        from sdv_language.encoder import identity
        from sdv_language.encoder import load as load_encoder
        from sdv_perception.checkpoint import load as load_seg
        from sdv_perception.segmenter_node import DEFAULT_CHECKPOINT as SEG

        self.runner = make_runner(config)
        if GUIDANCE in self.runner.needs:
            raise ValueError(
                f"{config.checkpoint} is a {self.runner.agent} checkpoint, which needs the route advisor's "
                "guidance: run it with sdv-benchmark --agent " + self.runner.agent
            )
        self.segmenter = load_seg(SEG, inference=True)[0] if seg == "pred" else None
        self.encoder, self.vocab, _ = load_encoder(ENC)
        self.encoder_identity = identity(self.encoder, self.vocab)
        self.embedding: np.ndarray | None = None
        self.text: str | None = None
        self.last: Any = None

    def reset(self, env: Any, spec: Any, route: Any, instruction: str) -> None:
        from sdv_control.policy.runtime.frame import TEXT
        from sdv_language.encoder import embed_text

        # a new trip: two episodes in a row with the same words must not share progress
        # (the memory policy keys its progress on the embedding when given no other key)
        self.runner.new_trip()
        self.embedding = embed_text(self.encoder, self.vocab, instruction)
        self.text = instruction
        if TEXT in self.runner.needs:
            why = self.runner.set_instruction(instruction)
            if why:
                raise ValueError(f"instruction {instruction!r} refused: {why}")

    def segment(self, obs: Any) -> np.ndarray:
        import torch

        from sdv_perception.classes import merge

        if self.segmenter is None:
            return merge(obs.semantic)
        with torch.inference_mode():
            x = torch.from_numpy(np.ascontiguousarray(obs.rgb)).permute(2, 0, 1)[None].float() / 255.0
            return self.segmenter(x).argmax(1)[0].numpy().astype(np.uint8)

    def act(self, obs: Any) -> tuple[Control, str | None]:
        from sdv_control.policy.network.modelv1 import LIGHT_INPUTS
        from sdv_control.policy.runtime.frame import Frame

        tl = obs.traffic_light
        state = tl.state if tl is not None else None
        frame = Frame(
            obs.rgb,
            self.segment(obs),
            obs.speed,
            yaw=obs.yaw,
            t=obs.time,
            depth=obs.depth,
            light_state=LIGHT_INPUTS.index(state) if state in LIGHT_INPUTS else 0,
            embedding=self.embedding,
            identity=self.encoder_identity,
            text=self.text,
        )
        out = self.runner.act_on(frame)
        self.last = out
        return out.control, out.command or None
