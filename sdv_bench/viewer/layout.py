"""The Foxglove layout of the viewer's channels, written with the installed foxglove-sdk's
own `foxglove.layouts` (so the file is in the format that SDK's app version reads):
`python -m sdv_bench.viewer.layout --out docs/foxglove_layout.json`.

Left: the camera overlay above the raw camera and the segmentation. Right: the 3D scene
following base_link through /tf (route, trajectory, car, NPCs, the camera's frustum from
its calibration) above a live plot of the speed, target speed and steering and one of
the command head's probabilities, then the prediction and the instruction as messages.
A test holds the committed file equal to what this writes.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Literal

import foxglove.layouts as fl

from sdv_base.cli import HelpFormatter


def layout_json() -> str:
    from sdv_control.policy.network.model import COMMAND_CLASSES  # p_<COMMAND> in /policy/prediction

    def split(direction: Literal["row", "column"], *items: tuple[float, fl.Content]) -> fl.SplitContainer:
        return fl.SplitContainer(direction=direction, items=[fl.SplitItem(proportion=p, content=c) for p, c in items])

    def image(topic: str, title: str) -> fl.ImagePanel:
        return fl.ImagePanel(title=title, config=fl.ImageConfig(image_mode=fl.ImageModeConfig(image_topic=topic)))

    def series(path: str, label: str) -> fl.PlotSeries:
        return fl.PlotSeries(value=f"/policy/prediction.{path}", label=label, enabled=True)

    scene = fl.ThreeDeePanel(
        title="map (follows base_link)",
        config=fl.ThreeDeeConfig(
            follow_tf="base_link",
            follow_mode="follow-position",
            topics={
                "/map": fl.BaseRendererSceneUpdateTopicSettings(visible=True),
                "/camera/camera_info": fl.BaseRendererCameraTopicSettings(visible=True, distance=3.0),
            },
            camera_state=fl.ThreeDeeCameraState(distance=120.0, perspective=False, phi=0.0, theta_offset=0.0),
        ),
    )
    motion = fl.PlotPanel(
        title="speed (m/s) and steering",
        config=fl.PlotConfig(
            paths=[series("speed", "speed"), series("target_speed", "target speed"), series("steer", "steer")],
            show_legend=True,
            time_range="latest",
        ),
    )
    commands = fl.PlotPanel(
        title="command probabilities",
        config=fl.PlotConfig(
            paths=[series(f"p_{c}", c.lower()) for c in COMMAND_CLASSES], min_y_value=0.0, max_y_value=1.0, show_legend=True
        ),
    )
    raw = lambda topic: fl.RawMessagesPanel(title=topic, config=fl.RawMessagesConfig(topic_path=topic, expansion="all"))  # noqa: E731
    left = split(
        "column",
        (0.55, image("/camera/overlay", "camera overlay")),
        (
            0.45,
            split(
                "row", (0.5, image("/camera/rgb/image_raw", "camera")), (0.5, image("/perception/segmentation", "segmentation"))
            ),
        ),
    )
    right = split(
        "column",
        (0.45, scene),
        (0.3, split("row", (0.5, motion), (0.5, commands))),
        (0.25, split("row", (0.6, raw("/policy/prediction")), (0.4, raw("/instruction")))),
    )
    return fl.Layout(content=split("row", (0.5, left), (0.5, right))).to_json()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sdv_bench.viewer.layout", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--out", default="docs/foxglove_layout.json", help="the layout file written")
    a = ap.parse_args(argv)
    Path(a.out).write_text(layout_json() + "\n")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
