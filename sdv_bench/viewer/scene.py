"""What the live view shows, as plain arrays and dicts (no rclpy, no server): the camera
frame with the segmentation laid over it and the policy's reading of the scene written
on it, and the map scene (the route, the driven trajectory, the car) as Foxglove
SceneUpdate entities. The `viewer` node only feeds these and sends the results."""

from __future__ import annotations

import math

import cv2
import numpy as np

from sdv_perception.classes import colorize


def overlay_frame(rgb: np.ndarray, seg7: np.ndarray | None, lines: list[str], alpha: float = 0.4, scale: int = 3) -> np.ndarray:
    """(H*scale, W*scale, 3) uint8 RGB: the camera, the segmentation blended in (where it
    has the frame's size), and `lines` of text at the top left on a dark band."""
    img: np.ndarray = np.asarray(rgb, np.uint8)
    if seg7 is not None and seg7.shape == img.shape[:2]:
        img = (img * (1 - alpha) + colorize(seg7).astype(np.float32) * alpha).astype(np.uint8)
    img = cv2.resize(img, (img.shape[1] * scale, img.shape[0] * scale), interpolation=cv2.INTER_NEAREST)
    if lines:
        band = 16 * len(lines) + 6
        img[:band] = (img[:band] * 0.35).astype(np.uint8)
        for i, text in enumerate(lines):
            cv2.putText(img, text[:90], (5, 15 + 16 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def jpeg(rgb: np.ndarray, quality: int = 80) -> bytes:
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(rgb[:, :, ::-1]), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def _num(value, default: float = math.nan) -> float:
    """A number from a prediction's string value; NaN for one that is not a number ('n/a',
    '': a fuzzed prediction once killed the viewer here)."""
    try:
        return float(value)
    except (TypeError, ValueError, OverflowError):
        return default


def prediction_lines(instruction: str, status: dict, pred: dict) -> list[str]:
    """The text written on the frame: the instruction in force (and whether it was
    understood), the predicted command, light, limit and speeds, and a memory policy's
    progress."""
    lines = [f"instruction: {instruction or '-'}"]
    if status and status.get("understood") is False:
        lines.append(f"not understood: {status.get('reason', '')}")
    if pred:
        cmd = pred.get("command", "")
        p = pred.get(f"p_{cmd}")
        lines.append(
            f"command {cmd}"
            + (f" ({_num(p):.2f})" if p not in (None, "") else "")
            + f"  light {pred.get('light_state', '-')} ({_num(pred.get('light_present', 0)):.2f})"
            + f"  limit {pred.get('limit_kmh', '-')} km/h"
        )
        lines.append(
            f"speed {_num(pred.get('speed', 0)):.1f} m/s  target {_num(pred.get('target_speed', 0)):.1f} m/s"
            + ("" if pred.get("ok", True) in (True, "1") else f"  BRAKING: {pred.get('reason', '')}")
        )
        if "junctions_passed" in pred:
            lines.append(
                f"junctions passed {pred['junctions_passed']}  turns {pred.get('turns_made')}  "
                f"step {pred.get('step')}  {' '.join(pred.get('manoeuvres', []))}"
            )
    return lines


def scene_update(
    route_xy: np.ndarray | None,
    trajectory_xy: list[tuple[float, float]],
    car: tuple[float, float, float] | None,
    npcs: list[tuple[float, float, float, float]] | None = None,
):
    """A Foxglove SceneUpdate in frame `map`: the route (green), the trajectory (blue), the
    car (a 4.5 x 1.8 m orange box) and the NPC vehicles (grey boxes, from sim/npc_poses)."""
    from foxglove.messages import (
        Color,
        CubePrimitive,
        LinePrimitive,
        LinePrimitiveLineType,
        Point3,
        Pose,
        Quaternion,
        SceneEntity,
        SceneUpdate,
        Vector3,
    )

    def line(name: str, pts, rgba) -> SceneEntity:
        return SceneEntity(
            frame_id="map",
            id=name,
            lines=[
                LinePrimitive(
                    type=LinePrimitiveLineType.LineStrip,
                    thickness=0.6,
                    points=[Point3(x=float(x), y=float(y), z=0.1) for x, y in pts],
                    color=Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]),
                )
            ],
        )

    entities = []
    if route_xy is not None and len(route_xy) > 1:
        entities.append(line("route", route_xy, (0.1, 0.8, 0.2, 0.9)))
    if len(trajectory_xy) > 1:
        entities.append(line("trajectory", trajectory_xy, (0.2, 0.4, 1.0, 1.0)))
    if car is not None:
        x, y, yaw = car
        entities.append(
            SceneEntity(
                frame_id="map",
                id="car",
                cubes=[
                    CubePrimitive(
                        pose=Pose(
                            position=Vector3(x=x, y=y, z=0.8),
                            orientation=Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)),
                        ),
                        size=Vector3(x=4.5, y=1.8, z=1.5),
                        color=Color(r=1.0, g=0.5, b=0.0, a=1.0),
                    )
                ],
            )
        )
    if npcs:
        entities.append(
            SceneEntity(
                frame_id="map",
                id="npcs",
                cubes=[
                    CubePrimitive(
                        pose=Pose(
                            position=Vector3(x=float(x), y=float(y), z=0.8),
                            orientation=Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)),
                        ),
                        size=Vector3(x=4.5, y=1.8, z=1.5),
                        color=Color(r=0.6, g=0.6, b=0.65, a=1.0),
                    )
                    for x, y, yaw, _ in npcs
                    if all(map(math.isfinite, (x, y, yaw)))
                ],
            )
        )
    return SceneUpdate(entities=entities)
