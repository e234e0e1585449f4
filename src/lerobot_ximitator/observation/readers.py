"""What the observation builder reads from a MuJoCo state besides images: target poses and the robot state.

* :func:`resolve_target` / :func:`read_object_pose`: a :class:`~.scene.TargetSpec` (body, joint, geom or
  site) resolved once to a MuJoCo frame, and the 9-d poses of such frames;
* :func:`state_reader`: ``ObservationConfig.state`` as a function ``data -> agent_pos``;
* :func:`read_camera_calibration`: a MuJoCo camera as a real RGB-D camera's calibration.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from lerobot_ximitator.observation.camera import MUJOCO_FROM_OPENCV, Intrinsics
from lerobot_ximitator.observation.depth import CameraCalibration
from lerobot_ximitator.observation.presets import ADROIT_HAND_JOINTS
from lerobot_ximitator.observation.scene import TargetSpec
from lerobot_ximitator.pose import pose9d_from_matrix_np


@dataclass(frozen=True)
class ResolvedTarget:
    """A :class:`~.scene.TargetSpec` resolved to a MuJoCo frame: ``kind`` "body" or "site" and its index."""

    spec: TargetSpec
    kind: str
    index: int


def resolve_target(model: Any, spec: TargetSpec, task: str) -> ResolvedTarget:
    obj_type = {
        "body": mujoco.mjtObj.mjOBJ_BODY,
        "joint": mujoco.mjtObj.mjOBJ_JOINT,
        "geom": mujoco.mjtObj.mjOBJ_GEOM,
        "site": mujoco.mjtObj.mjOBJ_SITE,
    }[spec.kind]
    idx = mujoco.mj_name2id(model, obj_type, spec.name)
    if idx < 0:
        raise RuntimeError(f"Target {spec} of task {task!r} does not exist in its MuJoCo model.")
    if spec.kind == "body":
        return ResolvedTarget(spec, "body", idx)
    if spec.kind == "joint":
        return ResolvedTarget(spec, "body", int(model.jnt_bodyid[idx]))
    if spec.kind == "geom":
        return ResolvedTarget(spec, "body", int(model.geom_bodyid[idx]))
    return ResolvedTarget(spec, "site", idx)


def read_object_pose(data: Any, targets: list[ResolvedTarget]) -> np.ndarray:
    """World poses of ``targets`` as (9n,) float32: per object ``[t(3), R[:,0](3), R[:,1](3)]``.

    Reads ``data.xpos/xmat`` (bodies) or ``data.site_xpos/site_xmat`` (sites) as they are; call
    ``mujoco.mj_forward`` first if positions may be stale.
    """
    out = []
    for t in targets:
        if t.kind == "body":
            pos, mat = data.xpos[t.index], data.xmat[t.index]
        else:
            pos, mat = data.site_xpos[t.index], data.site_xmat[t.index]
        out.append(pose9d_from_matrix_np(np.asarray(mat).reshape(3, 3), pos))
    return np.concatenate(out).astype(np.float32)


def _named_id(model: Any, kind: str, name: str, scene: str) -> int:
    """Id of the ``kind`` ("site", "body", "joint") called ``name``; RuntimeError if the model lacks it."""
    obj = {
        "site": mujoco.mjtObj.mjOBJ_SITE,
        "body": mujoco.mjtObj.mjOBJ_BODY,
        "joint": mujoco.mjtObj.mjOBJ_JOINT,
    }
    idx = int(mujoco.mj_name2id(model, obj[kind], name))
    if idx < 0:
        raise RuntimeError(
            f"{kind.capitalize()} {name!r}, which the observation state reads, is not in the model of {scene}"
        )
    return idx


def _site(model: Any, name: str, scene: str) -> int:
    return _named_id(model, "site", name, scene)


def _body(model: Any, name: str, scene: str) -> int:
    return _named_id(model, "body", name, scene)


def _qpos_addresses(model: Any, joints: tuple[str, ...] | list[str], scene: str) -> np.ndarray:
    ids = [_named_id(model, "joint", name, scene) for name in joints]
    return np.asarray([int(model.jnt_qposadr[j]) for j in ids], dtype=np.int64)


def state_reader(model: Any, state: str, scene: str = "this env") -> Callable[[Any], np.ndarray]:
    """A function ``data -> agent_pos (D,) float32`` for ``ObservationConfig.state`` on ``model``.

    Looks up the bodies, sites and joints once; raises RuntimeError if ``model`` lacks one (a state of
    another env family).
    """
    if state in ("tcp_fingers", "hand_fingers"):
        right, left = _site(model, "rightEndEffector", scene), _site(model, "leftEndEffector", scene)
        hand = _body(model, "hand", scene)

        def fingers(d: Any) -> np.ndarray:
            r, lft = d.site_xpos[right], d.site_xpos[left]
            # tcp_fingers: MetaWorld's tcp_center (finger midpoint); hand_fingers: the hand body, as DP3.
            first = (r + lft) / 2.0 if state == "tcp_fingers" else d.xpos[hand]
            return np.concatenate([first, r, lft]).astype(np.float32)

        return fingers
    if state == "hand_gripper":
        hand = _body(model, "hand", scene)
        rclaw, lclaw = _body(model, "rightclaw", scene), _body(model, "leftclaw", scene)

        def hand_gripper(d: Any) -> np.ndarray:
            gap = np.linalg.norm(d.xpos[rclaw] - d.xpos[lclaw])
            opening = np.clip(gap / 0.1, 0.0, 1.0)
            return np.concatenate([d.xpos[hand], [opening]]).astype(np.float32)

        return hand_gripper
    if state == "adroit_hand":
        adr = _qpos_addresses(model, ADROIT_HAND_JOINTS, scene)
        return lambda d: d.qpos[adr].astype(np.float32)
    if state == "fetch_gripper":
        grip = _site(model, "robot0:grip", scene)
        fingers_adr = _qpos_addresses(
            model, ("robot0:r_gripper_finger_joint", "robot0:l_gripper_finger_joint"), scene
        )
        return lambda d: np.concatenate([d.site_xpos[grip], d.qpos[fingers_adr]]).astype(np.float32)
    raise ValueError(f"Unknown observation state {state!r}")


def read_camera_calibration(
    model: Any, data: Any, cam_id: int, height: int, width: int, flipped: bool, color: str | None
) -> CameraCalibration:
    """MuJoCo camera ``cam_id`` rendered at ``height`` x ``width`` as a pinhole in OpenCV's camera frame,
    posed in the world frame (``data.cam_xpos`` / ``cam_xmat``, read now: a camera on a moving body has
    another pose at every step), depth in millimetres, ``color`` the colour camera registered to it.

    ``flipped``: the image is turned upright by flipping both axes, i.e. the camera turned half a turn
    about its optical axis (x and y negated).
    """
    fovy = float(model.cam_fovy[cam_id])
    rot = np.asarray(data.cam_xmat[cam_id], np.float64).reshape(3, 3) @ MUJOCO_FROM_OPENCV
    if flipped:
        rot = rot @ np.diag([-1.0, -1.0, 1.0])
    to_world = np.eye(4)
    to_world[:3, :3], to_world[:3, 3] = rot, data.cam_xpos[cam_id]
    intr = Intrinsics.mujoco(fovy, height, width)
    return CameraCalibration(intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy, to_world.tolist(),
                             depth_unit_m=0.001, color=color)  # fmt: skip
