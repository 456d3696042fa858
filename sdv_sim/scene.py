"""The PyBullet scene of a town: bodies for everything that stands on the ground,
distance culling, and the camera render composited over the ground raster.

Rendering uses TinyRenderer (no GPU, deterministic). The EGL plugin would be the fast
path on a GPU, but pybullet 3.2.7's EGL plugin segfaults on visual shapes built from
vertex arrays, which sdv's facades, roofs and signs are, so renderer='egl' is refused
with that reason. Traffic lamps are switched by moving lit lamp bodies in and out of
their housings (changeVisualShape has no effect under EGL, bullet3 #2571), so the scene
needs no change when the plugin is fixed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import semantics as sem
from ._pybullet import pb
from .building_layout import Part, building_parts
from .camera import CameraConfig
from .ground import G_TO_CLASS, GroundMap
from .textures import texture_path
from .town import Town
from .traffic import NPC_LENGTH, NPC_WIDTH
from .weather import Weather

MAX_LINKS = 16
LAMP_RGB = {"red": (255, 40, 30), "yellow": (255, 200, 20), "green": (40, 255, 90)}


@dataclass
class _Culled:
    uid: int
    links: list[int]  # -1 for the base, then link indices
    rgba: list[tuple[float, float, float, float]]
    center: tuple[float, float]
    radius: float
    visible: bool = True


def _face(n: tuple[float, float, float], c: np.ndarray, hw: float, hh: float, right, up):
    """One quad, counter-clockwise as seen from outside (TinyRenderer culls back faces)."""
    right, up = np.asarray(right, float), np.asarray(up, float)
    v = [c - right * hw - up * hh, c + right * hw - up * hh, c + right * hw + up * hh, c - right * hw + up * hh]
    return v, [[0, 0], [1, 0], [1, 1], [0, 1]], [list(n)] * 4


def box_mesh(hx: float, hy: float, hz: float, sides_only: bool = False):
    """Five textured faces of a box (no bottom), each face mapped to the whole texture."""
    verts: list = []
    uvs: list = []
    normals: list = []
    idx: list = []
    faces = [
        ((1, 0, 0), (hx, 0, 0), hy, hz, (0, 1, 0)),
        ((-1, 0, 0), (-hx, 0, 0), hy, hz, (0, -1, 0)),
        ((0, 1, 0), (0, hy, 0), hx, hz, (-1, 0, 0)),
        ((0, -1, 0), (0, -hy, 0), hx, hz, (1, 0, 0)),
    ]
    for n, c, hw, hh, right in faces:
        v, uv, nn = _face(n, np.array(c, float), hw, hh, right, (0, 0, 1))
        base = len(verts)
        verts += v
        uvs += uv
        normals += nn
        idx += [base, base + 1, base + 2, base, base + 2, base + 3]
    if not sides_only:
        v, uv, nn = _face((0, 0, 1), np.array([0, 0, hz]), hx, hy, (1, 0, 0), (0, 1, 0))
        base = len(verts)
        verts += v
        uvs += uv
        normals += nn
        idx += [base, base + 1, base + 2, base, base + 2, base + 3]
    return [list(map(float, p)) for p in verts], idx, uvs, normals


def quad_mesh(normal: tuple[int, int], hw: float, hh: float):
    """A textured quad facing `normal`, upright and unmirrored for a viewer in front."""
    right = (-normal[1], normal[0], 0.0)  # the viewer's right, looking along -normal
    v, uv, nn = _face((normal[0], normal[1], 0.0), np.zeros(3), hw, hh, right, (0, 0, 1))
    return [list(map(float, p)) for p in v], [0, 1, 2, 0, 2, 3], uv, nn


def prism_mesh(hx: float, hy: float, hz: float, ridge_x: bool):
    """A gabled roof: two slopes and two gable triangles, ridge along x or y."""
    if ridge_x:
        v = [[-hx, -hy, -hz], [hx, -hy, -hz], [hx, 0, hz], [-hx, 0, hz], [hx, hy, -hz], [-hx, hy, -hz]]
        tris = [(0, 1, 2), (0, 2, 3), (4, 5, 3), (4, 3, 2), (1, 4, 2), (5, 0, 3)]
    else:
        v = [[hx, -hy, -hz], [hx, hy, -hz], [0, hy, hz], [0, -hy, hz], [-hx, hy, -hz], [-hx, -hy, -hz]]
        tris = [(0, 1, 2), (0, 2, 3), (4, 5, 3), (4, 3, 2), (1, 4, 2), (5, 0, 3)]
    verts: list = []
    idx: list = []
    normals: list = []
    for a, b, c in tris:
        pa, pb_, pc = (np.array(v[k], float) for k in (a, b, c))
        n = np.cross(pb_ - pa, pc - pa)
        n /= np.linalg.norm(n) + 1e-9
        base = len(verts)
        verts += [pa.tolist(), pb_.tolist(), pc.tolist()]
        normals += [n.tolist()] * 3
        idx += [base, base + 1, base + 2, base, base + 2, base + 1]  # both sides
    return verts, idx, [[0, 0]] * len(verts), normals


class TownScene:
    """PyBullet bodies for one town, and a camera that renders them over the ground."""

    def __init__(self, town: Town, camera: CameraConfig, renderer: str = "tiny", cull_distance: float = 90.0):
        if renderer == "egl":
            # Measured with pybullet 3.2.7 on Mesa llvmpipe: the EGL plugin cannot convert
            # visual shapes built from vertex arrays ("issue extracting mesh") and the
            # process then segfaults; sdv's facades, roofs and signs are such meshes.
            raise ValueError(
                "renderer 'egl' is not supported: pybullet 3.2.7's EGL plugin crashes on mesh visual shapes; use 'tiny'"
            )
        if renderer != "tiny":
            raise ValueError(f"unknown renderer {renderer!r}; choose tiny")
        self.town, self.camera, self.renderer = town, camera, renderer
        self.cull_distance = cull_distance
        self.client = pb.connect(pb.DIRECT)
        self._egl_plugin = None
        if renderer == "egl":
            import pkgutil

            egl: Any = pkgutil.get_loader("eglRenderer")
            self._egl_plugin = pb.loadPlugin(egl.get_filename(), "_eglRendererPlugin", physicsClientId=self.client)
        self.ground = GroundMap(town)
        self._textures: dict[str, int] = {}
        self._shape_cache: dict[tuple, int] = {}
        self._class_of: dict[tuple[int, int], int] = {}  # (uid, link) -> semantic class
        self.building_of_uid: dict[int, int] = {}
        self._culled: list[_Culled] = []
        self._lamps: list[dict[str, list[tuple[int, np.ndarray, np.ndarray]]]] = []
        self._lamp_state: list[str | None] = []
        self._npc_uids: list[int] = []
        self._build()
        self._lut = self._make_lut()
        c = camera
        self._proj = pb.computeProjectionMatrixFOV(c.vfov_deg, c.aspect, c.near, c.far)
        self._ground_idx, self._ground_car, self._ground_depth = c.ground

    # --- construction -------------------------------------------------------------------
    def _texture(self, name: str) -> int:
        if name not in self._textures:
            self._textures[name] = pb.loadTexture(texture_path(name), physicsClientId=self.client)
        return self._textures[name]

    def _visual(self, part: Part) -> int:
        rgba = [c / 255 for c in part.rgb] + [1.0]
        hx, hy, hz = part.half
        key = (
            part.shape,
            round(hx, 2),
            round(hy, 2),
            round(hz, 2),
            tuple(part.normal),
            part.texture is not None,
            tuple(part.rgb),
        )
        if key in self._shape_cache:
            return self._shape_cache[key]
        cid = self.client
        if part.shape == "box" and part.texture is None:
            vid = pb.createVisualShape(pb.GEOM_BOX, halfExtents=list(part.half), rgbaColor=rgba, physicsClientId=cid)
        else:
            if part.shape == "box":
                v, i, uv, n = box_mesh(hx, hy, hz)
            elif part.shape == "quad":
                v, i, uv, n = quad_mesh(part.normal, hy if part.normal[0] != 0 else hx, hz)
            else:
                v, i, uv, n = prism_mesh(hx, hy, hz, ridge_x=part.normal[1] != 0)
            color = [1, 1, 1, 1] if part.texture else rgba
            vid = pb.createVisualShape(
                pb.GEOM_MESH, vertices=v, indices=i, uvs=uv, normals=n, rgbaColor=color, physicsClientId=cid
            )
        self._shape_cache[key] = vid
        return vid

    def _body(self, parts: list[Part], classes: list[int], cull: bool = True) -> int:
        """One multibody: the first part is the base, the rest fixed links."""
        base = np.array(parts[0].center)
        vids = [self._visual(p) for p in parts]
        n = len(parts) - 1
        assert n < MAX_LINKS
        uid = pb.createMultiBody(
            baseMass=0,
            baseCollisionShapeIndex=-1,
            baseVisualShapeIndex=vids[0],
            basePosition=base.tolist(),
            linkMasses=[0] * n,
            linkCollisionShapeIndices=[-1] * n,
            linkVisualShapeIndices=vids[1:],
            linkPositions=[(np.array(p.center) - base).tolist() for p in parts[1:]],
            linkOrientations=[[0, 0, 0, 1]] * n,
            linkInertialFramePositions=[[0, 0, 0]] * n,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * n,
            linkParentIndices=[0] * n,
            linkJointTypes=[pb.JOINT_FIXED] * n,
            linkJointAxis=[[0, 0, 1]] * n,
            physicsClientId=self.client,
        )
        rgbas: list[tuple[float, float, float, float]] = []
        for k, p in enumerate(parts):
            link = k - 1
            if p.texture:
                pb.changeVisualShape(
                    uid, link, textureUniqueId=self._texture(p.texture), rgbaColor=[1, 1, 1, 1], physicsClientId=self.client
                )
                rgbas.append((1.0, 1.0, 1.0, 1.0))
            else:
                rgbas.append((p.rgb[0] / 255, p.rgb[1] / 255, p.rgb[2] / 255, 1.0))
            self._class_of[(uid, link)] = classes[k]
        if cull:
            pts = np.array([p.center[:2] for p in parts])
            half = np.array([max(p.half[:2]) for p in parts])
            center = pts.mean(axis=0)
            radius = float(np.max(np.hypot(*(pts - center).T) + half)) + 1.0
            self._culled.append(_Culled(uid, list(range(-1, n)), rgbas, tuple(center), radius))
        return uid

    def _build(self) -> None:
        t = self.town
        for b in t.buildings:
            parts = building_parts(b)
            uid = self._body(parts, [sem.BUILDING] * len(parts))
            self.building_of_uid[uid] = b.id
        for lt in t.lights:
            fx, fy = lt.facing
            lamps: dict[str, list] = {"red": [], "yellow": [], "green": []}
            for x, y in lt.poles:
                parts = [
                    Part("box", (x, y, 1.9), (0.07, 0.07, 1.9), (70, 70, 72)),
                    Part("box", (x, y, 4.05), (0.2, 0.2, 0.62), (35, 35, 35)),
                ]
                lamp_slots = {}
                for state, z in (("red", 4.45), ("yellow", 4.05), ("green", 3.65)):
                    r, g, b_ = (int(c * 0.22) for c in LAMP_RGB[state])
                    slot = np.array((x + fx * 0.205, y + fy * 0.205, z))
                    hw = (0.005, 0.15) if abs(fx) > 0.5 else (0.15, 0.005)
                    parts.append(Part("box", tuple(slot), (hw[0], hw[1], 0.15), (r, g, b_)))
                    lamp_slots[state] = slot
                self._body(parts, [sem.POLE] + [sem.TRAFFIC_LIGHT] * 4)
                for state, slot in lamp_slots.items():
                    hw = (0.008, 0.15) if abs(fx) > 0.5 else (0.15, 0.008)
                    lit = Part("box", (float(slot[0]), float(slot[1]), float(slot[2])), (hw[0], hw[1], 0.15), LAMP_RGB[state])
                    hidden = slot - np.array([fx, fy, 0.0]) * 0.25  # inside the housing
                    uid = self._body([lit], [sem.TRAFFIC_LIGHT])
                    pb.resetBasePositionAndOrientation(uid, hidden.tolist(), [0, 0, 0, 1], physicsClientId=self.client)
                    # Shown in its own slot (red on top), a hair in front of the dark lens.
                    lamps[state].append((uid, slot + np.array([fx, fy, 0.0]) * 0.01, hidden))
            self._lamps.append(lamps)
            self._lamp_state.append(None)
        for sg in t.signs:
            x, y = sg.position
            fx, fy = sg.facing
            normal = (int(round(fx)), int(round(fy)))
            tex = "stop" if sg.kind == "stop" else f"speed_{sg.value}"
            zc = 2.45
            half = (0.55 * abs(fy) + 0.01, 0.55 * abs(fx) + 0.01, 0.55)
            parts = [
                Part("box", (x, y, 1.0), (0.05, 0.05, 1.0), (150, 150, 150)),
                Part("quad", (x + fx * 0.04, y + fy * 0.04, zc), half, (255, 255, 255), tex, normal),
                Part("quad", (x - fx * 0.04, y - fy * 0.04, zc), half, (160, 160, 160), None, (-normal[0], -normal[1])),
            ]
            self._body(parts, [sem.POLE, sem.TRAFFIC_SIGN, sem.TRAFFIC_SIGN])

    def _make_lut(self) -> np.ndarray:
        n_uid = pb.getNumBodies(physicsClientId=self.client) + 64
        lut = np.zeros(n_uid * MAX_LINKS, np.uint8)
        for (uid, link), cls in self._class_of.items():
            lut[uid * MAX_LINKS + link + 1] = cls
        return lut

    def set_npcs(self, colors: list[tuple[int, int, int]]) -> None:
        """Make exactly len(colors) NPC car bodies exist, coloured as given."""
        while len(self._npc_uids) < len(colors):
            parts = [
                Part("box", (0, 0, 0.55), (NPC_LENGTH / 2, NPC_WIDTH / 2, 0.38), (200, 200, 200)),
                Part("box", (-0.3, 0, 1.22), (1.2, 0.8, 0.3), (40, 48, 60)),
            ]
            uid = self._body(parts, [sem.VEHICLE, sem.VEHICLE], cull=False)
            self._npc_uids.append(uid)
            self._lut = self._make_lut()
        for k, uid in enumerate(self._npc_uids):
            if k < len(colors):
                pb.changeVisualShape(uid, -1, rgbaColor=[c / 255 for c in colors[k]] + [1], physicsClientId=self.client)
            else:
                pb.resetBasePositionAndOrientation(uid, [0, 0, -50], [0, 0, 0, 1], physicsClientId=self.client)
        self._active_npcs = len(colors)

    def move_npcs(self, poses: list[tuple[float, float, float]]) -> None:
        for uid, (x, y, yaw) in zip(self._npc_uids, poses, strict=False):
            q = pb.getQuaternionFromEuler([0, 0, yaw])
            pb.resetBasePositionAndOrientation(uid, [x, y, 0.0], q, physicsClientId=self.client)

    def set_light_states(self, states: list[str]) -> None:
        """Show the lit lamp of each traffic light ('red' | 'yellow' | 'green')."""
        for k, state in enumerate(states):
            if self._lamp_state[k] == state:
                continue
            for name, heads in self._lamps[k].items():
                for uid, shown, hidden in heads:
                    pos = shown if name == state else hidden
                    pb.resetBasePositionAndOrientation(uid, pos.tolist(), [0, 0, 0, 1], physicsClientId=self.client)
            self._lamp_state[k] = state

    # --- rendering ----------------------------------------------------------------------
    def _cull(self, eye: np.ndarray, fwd: np.ndarray) -> None:
        if self.renderer == "egl":
            return
        f2 = fwd[:2] / (np.linalg.norm(fwd[:2]) + 1e-9)
        half = self.camera.hfov_rad / 2 + math.radians(8)
        tan_h = math.tan(min(half, math.radians(89)))
        for c in self._culled:
            rx, ry = c.center[0] - eye[0], c.center[1] - eye[1]
            dist = math.hypot(rx, ry)
            along = rx * f2[0] + ry * f2[1]
            lat = abs(-rx * f2[1] + ry * f2[0])
            vis = dist - c.radius < self.cull_distance and along + c.radius > 0 and lat - c.radius < (along + c.radius) * tan_h
            if vis != c.visible:
                for link, rgba in zip(c.links, c.rgba, strict=False):
                    pb.changeVisualShape(
                        c.uid, link, rgbaColor=list(rgba[:3]) + [1.0 if vis else 0.0], physicsClientId=self.client
                    )
                c.visible = vis

    def render(self, x: float, y: float, yaw: float, weather: Weather) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """RGB (H, W, 3) uint8, z-depth (H, W) float32 m, classes (H, W) uint8, body uids."""
        cam = self.camera
        eye, fwd, up = cam.pose_world(x, y, yaw)
        self._cull(eye, fwd)
        view = pb.computeViewMatrix(eye.tolist(), (eye + fwd).tolist(), up.tolist())
        ld = np.array(weather.light_direction, float)
        kwargs = {}
        if self.renderer == "tiny":
            kwargs = dict(
                renderer=pb.ER_TINY_RENDERER,
                lightDirection=(ld * 100).tolist(),
                lightColor=list(weather.light_color),
                lightAmbientCoeff=weather.ambient,
                lightDiffuseCoeff=weather.diffuse,
                lightSpecularCoeff=0.05,
                shadow=0,
            )
        else:
            kwargs = dict(renderer=pb.ER_BULLET_HARDWARE_OPENGL)
        _, _, rgba, zbuf, seg = pb.getCameraImage(cam.width, cam.height, view, self._proj, physicsClientId=self.client, **kwargs)
        rgba = np.asarray(rgba, np.uint8).reshape(cam.height, cam.width, 4)
        zbuf = np.asarray(zbuf, np.float32).reshape(cam.height, cam.width)
        seg = np.asarray(seg, np.int32).reshape(cam.height, cam.width)
        n, f = cam.near, cam.far
        depth = (f * n / (f - (f - n) * zbuf)).astype(np.float32)
        bg = seg < 0
        uid = np.where(bg, 0, seg & 0xFFFFFF)
        link = np.where(bg, -1, (seg >> 24) - 1)
        key = np.where(bg, 0, uid * MAX_LINKS + link + 1)
        classes = self._lut[np.clip(key, 0, len(self._lut) - 1)]
        rgb = rgba[:, :, :3].astype(np.float32)

        # Ground and sky where PyBullet drew nothing.
        flat_bg = bg.reshape(-1)
        sel = flat_bg[self._ground_idx]
        gi = self._ground_idx[sel]
        pts = self._ground_car[sel]
        c, s = math.cos(yaw), math.sin(yaw)
        world = np.empty_like(pts)
        world[:, 0] = x + c * pts[:, 0] - s * pts[:, 1]
        world[:, 1] = y + s * pts[:, 0] + c * pts[:, 1]
        codes = self.ground.sample(world)
        shade = weather.ambient + weather.diffuse * max(0.0, ld[2] / np.linalg.norm(ld))
        ground_rgb = self.ground.surface_rgb(codes, world, weather) * min(1.15, shade)
        rgb_flat = rgb.reshape(-1, 3)
        depth_flat = depth.reshape(-1)
        cls_flat = classes.reshape(-1)
        sky = flat_bg.copy()
        sky[gi] = False
        rgb_flat[sky] = weather.sky_rgb
        depth_flat[sky] = cam.far
        cls_flat[sky] = sem.UNLABELED
        rgb_flat[gi] = ground_rgb
        depth_flat[gi] = self._ground_depth[sel]
        cls_flat[gi] = G_TO_CLASS[codes]
        return rgb, depth, classes, np.where(bg, -1, uid)

    def close(self) -> None:
        if self.client is not None and pb.isConnected(self.client):
            pb.disconnect(self.client)
        self.client = None
