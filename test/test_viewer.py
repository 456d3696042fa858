"""The `viewer` node: a real WebSocket client (the Foxglove protocol) subscribes to its
channels and receives the camera overlay as a decodable JPEG and the policy's
prediction as JSON, from messages published on the graph's topics."""

from __future__ import annotations

import asyncio
import json
import struct
import threading

import cv2
import numpy as np

from sdv_bench.viewer.scene import overlay_frame, prediction_lines


def test_overlay_writes_the_state_on_the_frame():
    rgb = np.full((88, 200, 3), 100, np.uint8)
    seg = np.zeros((88, 200), np.uint8)
    seg[60:] = 1
    lines = prediction_lines(
        "turn left at the next junction",
        {"understood": True},
        {
            "command": "LEFT",
            "p_LEFT": "0.9",
            "light_state": "red",
            "light_present": "0.8",
            "limit_kmh": "30",
            "speed": "3.2",
            "target_speed": "0.0",
            "ok": "1",
            "junctions_passed": "1",
            "turns_made": "0",
            "step": "1",
            "manoeuvres": "STRAIGHT",
        },
    )
    assert lines[0].endswith("next junction") and "LEFT (0.90)" in lines[1] and "junctions passed 1" in lines[-1]
    out = overlay_frame(rgb, seg, lines, scale=3)
    assert out.shape == (264, 600, 3)
    assert not np.array_equal(out[240], np.full_like(out[240], 100))  # road tinted by the overlay
    # a refused instruction is shown; a segmentation of another size is left out, not fatal
    assert "not understood: why" in prediction_lines("x", {"understood": False, "reason": "why"}, {})[1]
    assert overlay_frame(rgb, np.zeros((10, 10), np.uint8), [], scale=1).shape == (88, 200, 3)


def test_viewer_streams_to_a_websocket_client(ros_context):
    import websockets
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter as P
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sdv_interfaces.msg import PolicyPrediction
    from sensor_msgs.msg import Image

    from sdv_bench.viewer.viewer_node import ViewerNode
    from sdv_sim import ros_io

    ctx, _ = ros_context
    viewer = ViewerNode(context=ctx, parameter_overrides=[P("port", value=0), P("max_rate_hz", value=50.0)])
    probe = Node("probe", context=ctx)
    cam = probe.create_publisher(Image, "camera/rgb/image_raw", QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
    pred = probe.create_publisher(
        PolicyPrediction, "policy/prediction", QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    )
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(viewer)
    ex.add_node(probe)
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            ex.spin_once(timeout_sec=0.02)

    t = threading.Thread(target=spin, daemon=True)
    t.start()

    def publish():
        m = PolicyPrediction(ok=True, command="RIGHT", speed=4.25, command_names=["RIGHT"], command_probs=[0.8])
        pred.publish(m)
        img = np.zeros((88, 200, 3), np.uint8)
        img[:, 100:] = (0, 200, 0)
        cam.publish(ros_io.image_msg(img, "rgb8", ros_io.stamp_of(1.0)))

    async def client():
        async with websockets.connect(f"ws://127.0.0.1:{viewer.server.port}", subprotocols=["foxglove.sdk.v1"]) as ws:
            chans = {}
            wanted = {"/camera/overlay", "/policy/prediction", "/camera/rgb/image_raw", "/perception/segmentation", "/tf"}
            while not wanted <= chans.keys():
                msg = json.loads(await asyncio.wait_for(ws.recv(), 10))
                if msg["op"] == "advertise":
                    chans.update({c["topic"]: c for c in msg["channels"]})
            assert chans["/camera/overlay"]["schemaName"] == "foxglove.CompressedImage"
            assert chans["/camera/rgb/image_raw"]["schemaName"] == "foxglove.RawImage"
            assert chans["/camera/camera_info"]["schemaName"] == "foxglove.CameraCalibration"
            assert chans["/tf"]["schemaName"] == "foxglove.FrameTransform"
            await ws.send(
                json.dumps(
                    {
                        "op": "subscribe",
                        "subscriptions": [
                            {"id": 1, "channelId": chans["/camera/overlay"]["id"]},
                            {"id": 2, "channelId": chans["/policy/prediction"]["id"]},
                        ],
                    }
                )
            )
            got: dict[int, bytes] = {}
            for _ in range(100):
                if len(got) == 2:
                    break
                publish()
                try:
                    m = await asyncio.wait_for(ws.recv(), 0.3)
                except TimeoutError:
                    continue
                if isinstance(m, bytes) and m[0] == 1:  # message data: op, subscription, log time, payload
                    got[struct.unpack("<I", m[1:5])[0]] = m[13:]
            return got

    try:
        got = asyncio.run(client())
        assert set(got) == {1, 2}
        p = json.loads(got[2])
        assert p["command"] == "RIGHT" and p["speed"] == 4.25 and p["ok"] is True  # numbers as numbers
        assert abs(p["p_RIGHT"] - 0.8) < 1e-6
        from foxglove.messages import CompressedImage

        frame = CompressedImage.decode(got[1]) if hasattr(CompressedImage, "decode") else None
        data = frame.data if frame is not None else got[1]
        jpg = cv2.imdecode(np.frombuffer(data[data.find(b"\xff\xd8") :], np.uint8), cv2.IMREAD_COLOR)
        assert jpg is not None and jpg.shape == (264, 600, 3)
        assert jpg[200, 500, 1] > 150 and jpg[200, 50, 1] < 60  # the green half is where it was
        assert viewer.counts["frames_sent"] >= 1 and viewer.counts["bad_frames"] == 0
    finally:
        stop.set()
        t.join(timeout=5)
        ex.shutdown()
        viewer.destroy_node()
        probe.destroy_node()


def test_shipped_layout_is_the_one_the_sdk_writes_and_shows_every_channel():
    import os

    from sdv_bench.viewer.layout import layout_json

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    text = open(os.path.join(root, "docs", "foxglove_layout.json")).read()
    assert text == layout_json() + "\n", "regenerate: python -m sdv_bench.viewer.layout"
    layout = json.loads(text)
    for topic in ("/camera/overlay", "/camera/rgb/image_raw", "/perception/segmentation", "/map", "/camera/camera_info"):
        assert topic in text, topic
    for path in ("/policy/prediction.speed", "/policy/prediction.steer", "/policy/prediction.p_LEFT", "/instruction"):
        assert path in text, path  # plotted live: numbers, not strings, on the channel
    assert layout["version"] == 1 and layout["content"]["type"] == "split"
