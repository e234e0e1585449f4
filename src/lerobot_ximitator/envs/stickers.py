"""ArUco stickers on the target objects of our simulators, and the objects' meshes (``--sticker.enabled``).

For measuring the pose labeller (:mod:`lerobot_ximitator.labels`) against the simulator's true poses,
``lerobot-ximitator-record --obs.depth=true --sticker.enabled=true`` glues a printed marker on a face of
each target object, draws it into the depth camera's colour image (:func:`~lerobot_ximitator.observation.sticker.draw_sticker`:
hidden where something nearer covers it), and writes with the recording what a person labelling a real
recording would write by hand:

* ``meta/markers.json``: per object, the marker's dictionary, id, size and its pose on the object
  (``marker_to_object``), the file ``lerobot-ximitator-label-poses --markers=`` reads;
* ``meta/objects.json`` with ``meta/objects/<k>.ply``: each object's visible geometry as a mesh in its
  own frame (metres), the file ``--objects=`` reads for depth tracking.

The sticker goes on the largest visible geom of the object's body, on the face of that geom's bounding
box that the camera sees and that faces it most squarely at the first reset, as large as ``size_m`` or
as the face allows.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from lerobot_ximitator.observation.camera import Intrinsics
from lerobot_ximitator.observation.depth import CameraCalibration
from lerobot_ximitator.observation.sticker import draw_sticker, marker_image, sticker_side_m
from lerobot_ximitator.pose import pose9d_to_matrix_np

VISIBLE_GROUPS = (0, 1, 2)
"""Geom groups MuJoCo draws by default: what a camera sees (collision geoms sit in groups 3-5 here)."""


@dataclass
class StickerConfig:
    """``--sticker.*``: glue an ArUco marker on each target object (needs ``--obs.depth=true``).

    Attributes:
        enabled: draw the stickers and write ``meta/markers.json`` and the objects' meshes.
        dictionary: OpenCV's marker dictionary.
        size_m: side of the marker's black square (m); smaller where the face is smaller.
        first_id: object k carries marker id ``first_id + k``.
    """

    enabled: bool = False
    dictionary: str = "DICT_4X4_50"
    size_m: float = 0.04
    first_id: int = 0


def _quat_matrix(quat: np.ndarray) -> np.ndarray:
    out = np.zeros(9)
    mujoco.mju_quat2Mat(out, np.asarray(quat, np.float64))
    return out.reshape(3, 3)


def _geom_to_body(model: Any, geom: int) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = _quat_matrix(model.geom_quat[geom])
    t[:3, 3] = model.geom_pos[geom]
    return t


def body_visible_geoms(model: Any, body: int) -> list[int]:
    """The body's geoms a camera sees (groups 0-2, not fully transparent)."""
    return [g for g in range(model.ngeom)
            if model.geom_bodyid[g] == body and model.geom_group[g] in VISIBLE_GROUPS and model.geom_rgba[g][3] > 0]  # fmt: skip


def body_mesh(model: Any, body: int):
    """The body's visible geometry as one ``trimesh.Trimesh`` in the body's frame (metres)."""
    import trimesh

    parts = []
    for g in body_visible_geoms(model, body):
        kind, size = int(model.geom_type[g]), model.geom_size[g]
        if kind == mujoco.mjtGeom.mjGEOM_MESH:
            m = int(model.geom_dataid[g])
            v0, nv = int(model.mesh_vertadr[m]), int(model.mesh_vertnum[m])
            f0, nf = int(model.mesh_faceadr[m]), int(model.mesh_facenum[m])
            part = trimesh.Trimesh(
                model.mesh_vert[v0 : v0 + nv].copy(), model.mesh_face[f0 : f0 + nf].copy(), process=False
            )
        elif kind == mujoco.mjtGeom.mjGEOM_BOX:
            part = trimesh.creation.box(extents=2 * size)
        elif kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
            part = trimesh.creation.cylinder(radius=size[0], height=2 * size[1], sections=48)
        elif kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
            part = trimesh.creation.capsule(radius=size[0], height=2 * size[1], count=[24, 24])
        elif kind == mujoco.mjtGeom.mjGEOM_SPHERE:
            part = trimesh.creation.icosphere(subdivisions=3, radius=size[0])
        elif kind == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
            part = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
            part.apply_scale(size)
        else:
            continue  # planes, height fields: not part of a movable object
        part.apply_transform(_geom_to_body(model, g))
        parts.append(part)
    if not parts:
        raise ValueError(f"body {model.body(body).name!r} has no visible geom to make a mesh of")
    return trimesh.util.concatenate(parts)


def sticker_placement(
    model: Any,
    data: Any,
    body: int,
    body_to_world: np.ndarray,
    camera: CameraCalibration,
    depth_m: np.ndarray,
    size_m: float,
    dictionary: str,
) -> tuple[np.ndarray, float]:
    """Where the sticker goes on ``body``: (marker_to_body 4x4, marker size in m). See the module doc.

    Of the faces whose centre the camera sees (the render's depth there is the face's own, so not inside
    a cabinet or behind the robot), the one that faces the camera most squarely; if none is seen, the
    most squarely facing one.
    """
    camera_to_world = np.asarray(camera.camera_to_base, np.float64)
    camera_pos = camera_to_world[:3, 3]
    geoms = body_visible_geoms(model, body)
    if not geoms:
        raise ValueError(f"body {model.body(body).name!r} has no visible geom to put a sticker on")
    geom = max(geoms, key=lambda g: float(np.prod(model.geom_aabb[g][3:])))
    centre, half = model.geom_aabb[geom][:3], model.geom_aabb[geom][3:]
    geom_to_body = _geom_to_body(model, geom)
    geom_to_world = body_to_world @ geom_to_body
    best = None
    for axis in range(3):
        for sign in (1.0, -1.0):
            normal_g = np.zeros(3)
            normal_g[axis] = sign
            face_g = centre + normal_g * half
            face_w = geom_to_world[:3, :3] @ face_g + geom_to_world[:3, 3]
            to_cam = camera_pos - face_w
            facing = float(geom_to_world[:3, :3] @ normal_g @ to_cam) / (np.linalg.norm(to_cam) + 1e-12)
            seen = _point_seen(face_w, camera_to_world, camera.intrinsics, depth_m)
            if best is None or (seen, facing) > best[:2]:
                best = (seen, facing, axis, sign, face_g)
    _, _, axis, sign, face_g = best
    # marker z = the face's outward normal; marker x along the face's longer in-plane axis
    others = [a for a in range(3) if a != axis]
    long_axis, short_axis = sorted(others, key=lambda a: -half[a])
    z = np.zeros(3)
    z[axis] = sign
    x = np.zeros(3)
    x[long_axis] = 1.0
    y = np.cross(z, x)
    marker_to_geom = np.eye(4)
    marker_to_geom[:3, :3] = np.stack([x, y, z], axis=1)
    fits = 2.0 * half[short_axis] * 0.9  # the whole sticker, margin included, on the face
    size = min(size_m, fits * size_m / sticker_side_m(dictionary, size_m))
    # Where on the face: the spot nearest its centre where the sticker lies flat on the body's surface
    # and the camera sees all of it at the first reset (a drawer's handle crosses the middle of its
    # front), on a 7 x 7 grid of spots. Each of a 9 x 9 grid of the sticker's points is found on the
    # surface by a ray cast along the face's inward normal (mj_ray): it must hit this body, all at one
    # depth (within 0.5 mm: flat), and be seen (the render's depth there is its own).
    side = sticker_side_m(dictionary, size)
    room = [max(half[a] - side / 2.0, 0.0) for a in (long_axis, short_axis)]
    spots = sorted(
        ((i, j) for i in np.linspace(-1, 1, 7) for j in np.linspace(-1, 1, 7)),
        key=lambda ij: ij[0] ** 2 + ij[1] ** 2,
    )
    grid = np.array([(a, b) for a in np.linspace(-1, 1, 9) for b in np.linspace(-1, 1, 9)]) * side / 2.0
    rot_w, normal_w = geom_to_world[:3, :3], geom_to_world[:3, :3] @ z
    chosen = None
    for i, j in spots:
        centre = face_g + x * i * room[0] + y * j * room[1]
        depths = []
        for a, b in grid:
            start = rot_w @ (centre + x * a + y * b + 0.05 * z) + geom_to_world[:3, 3]
            dist, hit = _ray_to_body(model, data, start, -normal_w, body)
            if hit is None or not _point_seen(hit, camera_to_world, camera.intrinsics, depth_m, normal_w):
                break
            depths.append(dist)
        if len(depths) == len(grid) and max(depths) - min(depths) <= 5e-4:
            chosen = centre - (float(np.mean(depths)) - 0.05) * z  # on the surface itself
            break
    if chosen is None:
        raise ValueError(f"no flat spot of {size * 100:.1f} cm on body {model.body(body).name!r} that the camera "
                         "sees whole: try a smaller --sticker.size_m or another --obs.camera_name")  # fmt: skip
    marker_to_geom[:3, 3] = chosen + 1e-4 * z  # a tenth of a millimetre proud of the surface
    return geom_to_body @ marker_to_geom, float(size)


def _ray_to_body(
    model: Any, data: Any, start: np.ndarray, direction: np.ndarray, body: int
) -> tuple[float, np.ndarray | None]:
    """The first visible geom a ray meets (``mujoco.mj_ray``): (distance, hit point) if it is ``body``'s."""
    geom = np.array([-1], np.int32)
    groups = np.array([1 if g in VISIBLE_GROUPS else 0 for g in range(6)], np.uint8)
    dist = mujoco.mj_ray(model, data, start, direction, groups, 1, -1, geom)
    if dist < 0 or geom[0] < 0 or model.geom_bodyid[geom[0]] != body:
        return float(dist), None
    return float(dist), start + dist * direction


def _point_seen(
    point: np.ndarray,
    camera_to_world: np.ndarray,
    k: Intrinsics,
    depth_m: np.ndarray,
    normal: np.ndarray | None = None,
    tol: float = 0.003,
) -> bool:
    """Whether the render shows ``point`` (world): it is in the image, and the surface the pixel shows
    is the point's own: within ``tol`` of the point along the surface's ``normal`` (a face seen at a
    slant changes depth by several mm from one pixel to the next), or along the ray without a normal."""
    cam = np.linalg.inv(camera_to_world) @ np.append(point, 1.0)
    if cam[2] <= 0:
        return False
    u, v = int(round(k.fx * cam[0] / cam[2] + k.cx)), int(round(k.fy * cam[1] / cam[2] + k.cy))
    if not (0 <= u < k.width and 0 <= v < k.height):
        return False
    z = float(depth_m[v, u])
    if not np.isfinite(z):
        return False
    if normal is None:
        return abs(z - cam[2]) <= tol
    shown = (
        camera_to_world[:3, :3] @ np.array([(u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z])
        + camera_to_world[:3, 3]
    )
    return abs(float(np.asarray(normal) @ (shown - point))) <= tol


class StickerPainter:
    """Draws each target object's sticker into the depth camera's image of every observation.

    Built after the env's first reset (the face is chosen from that pose and kept).

    Args:
        env: one of our eval envs with ``obs.depth`` (``env.builder``: the observation builder).
        config: the sticker settings.
    """

    def __init__(self, env: Any, config: StickerConfig, obs: dict[str, Any]) -> None:
        builder = env.builder
        if not builder.config.depth:
            raise ValueError("--sticker.enabled needs an RGB-D recording: add --obs.depth=true")
        self.builder, self.config = builder, config
        self.camera = builder.config.camera_name
        calib = builder.camera_calibration()
        self.intrinsics = calib.intrinsics
        self.camera_to_world = np.asarray(calib.camera_to_base, np.float64)
        model, poses = builder.model, builder.object_pose().reshape(-1, 9)
        depth = self._depth_m(obs, (calib.height, calib.width))
        self.markers = []
        for k, target in enumerate(builder.targets):
            if target.kind != "body":
                raise ValueError(f"stickers go on bodies; target {target.spec} is a {target.kind}")
            marker_to_body, size = sticker_placement(
                model, builder.data, target.index, pose9d_to_matrix_np(poses[k])[0], calib, depth, config.size_m, config.dictionary,
            )  # fmt: skip
            marker_id = config.first_id + k
            self.markers.append({
                "marker_id": marker_id, "size_m": size, "marker_to_object": marker_to_body.tolist(),
                "image": marker_image(config.dictionary, marker_id), "side_m": sticker_side_m(config.dictionary, size),
            })  # fmt: skip

    def paint(self, obs: dict[str, Any], object_pose: np.ndarray) -> dict[str, Any]:
        """The observation with the stickers drawn into ``camera_name``'s colour image (a new dict)."""
        pixels = obs["pixels"]
        image = pixels[self.camera] if isinstance(pixels, dict) else pixels
        depth = self._depth_m(obs, image.shape[:2])
        for k, marker in enumerate(self.markers):
            marker_to_world = pose9d_to_matrix_np(object_pose.reshape(-1, 9)[k])[0] @ np.asarray(
                marker["marker_to_object"]
            )
            image, _ = draw_sticker(image, depth, self.intrinsics, self.camera_to_world, marker_to_world,
                                    marker["image"], marker["side_m"])  # fmt: skip
        pixels = {**pixels, self.camera: image} if isinstance(pixels, dict) else image
        return {**obs, "pixels": pixels}

    def _depth_m(self, obs: dict[str, Any], shape: tuple[int, int]) -> np.ndarray:
        """The observation's depth (uint16 mm) in metres; inf where there is no measurement (nothing near)."""
        depth = np.asarray(obs[f"{self.camera}_depth"]).reshape(shape).astype(np.float64) * 1e-3
        depth[depth == 0.0] = np.inf
        return depth

    def markers_file(self) -> dict[str, Any]:
        """``meta/markers.json``: what ``lerobot-ximitator-label-poses --markers=`` reads."""
        return {
            "dictionary": self.config.dictionary,
            "objects": [{k: m[k] for k in ("marker_id", "size_m", "marker_to_object")} for m in self.markers],
        }

    def write_meshes(self, root: Path) -> dict[str, Any]:
        """Write ``meta/objects/<k>.ply`` under ``root``; returns ``meta/objects.json``'s content."""
        out = root / "meta" / "objects"
        out.mkdir(parents=True, exist_ok=True)
        objects = []
        for k, target in enumerate(self.builder.targets):
            body_mesh(self.builder.model, target.index).export(out / f"{k}.ply")
            objects.append({"name": str(target.spec), "mesh": f"objects/{k}.ply", "mesh_unit_m": 1.0})
        return {"objects": objects}
