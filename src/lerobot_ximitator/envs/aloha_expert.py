"""Scripted experts for LeRobot's ``--env.type=aloha`` (gym-aloha): transfer-cube and insertion.

gym-aloha's bimanual ViperX arms take absolute joint targets (6 joints + a normalised gripper per arm,
0 closed and 1 open) through position actuators. The experts here plan in the task's geometry instead:
each arm follows waypoints of its tool point (between the fingers, :data:`TOOL_POINT` along the gripper
link's x axis) and orientation, and every step turns the current waypoint into joint targets with
damped least-squares inverse kinematics on a scratch copy of the simulator state
(:class:`ArmController`), plus the static load the position actuators must hold (MuJoCo's bias forces
over each actuator's stiffness), so that the arm reaches the target instead of sagging below it.

Waypoints are planned from the objects' poses at reset; the last approach of the second hand (the
cube's handover, the peg into the socket) follows the object where it actually is in the other hand,
since grasps slip by a few millimetres. The experts read the simulator (privileged, as every scripted
demonstrator does); the policies trained on their demos see only LeRobot's observation.

Task facts (gym-aloha 0.1.5 ``tasks/sim.py``, ``assets/*.xml``): the cube (4 cm) starts at x in [0, 0.2],
y in [0.4, 0.6], on the right arm's side; success (reward 4) is the left gripper's finger touching it
while it is off the table. The peg (12 x 2 x 2 cm) starts at x in [0.1, 0.2] on the right, the socket
(a 12 cm tube, 3.6 cm inside, with a pin in its middle) at x in [-0.2, -0.1] on the left; success is the
peg touching the pin, i.e. pushed 2 cm into the socket.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

ARM_JOINTS = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate")
TOOL_POINT = np.array([0.10, 0.0, 0.0])
"""The point the waypoints steer, in the gripper link's frame (m): between the finger pads, 5 cm above
the fingertips (measured: open fingers touch the table with this point 5.3 cm above it)."""

CONTROL_SUBSTEPS = 10
"""gym-aloha's ``n_sub_steps``: one env step is 10 physics steps of 2 ms (50 fps)."""

Target = np.ndarray | Callable[[], np.ndarray]


def tool_down(finger_axis_y: float) -> np.ndarray:
    """Rotation of a gripper pointing straight down, its fingers closing along world y (sign: which way
    the gripper's own y axis points; the natural one for each arm avoids a half turn of the wrist)."""
    x = np.array([0.0, 0.0, -1.0])
    y = np.array([0.0, finger_axis_y, 0.0])
    return np.stack([x, y, np.cross(x, y)], axis=1)


def tool_level(pointing_x: float) -> np.ndarray:
    """Rotation of a gripper pointing along world ``pointing_x`` * x, its fingers closing vertically."""
    x = np.array([pointing_x, 0.0, 0.0])
    y = np.array([0.0, 0.0, 1.0])
    return np.stack([x, y, np.cross(x, y)], axis=1)


class ArmController:
    """Joint targets that put one arm's tool point at a pose: IK plus the load the actuators must hold.

    Args:
        model: the ``mujoco.MjModel`` of the scene (``physics.model.ptr``).
        side: ``"left"`` or ``"right"`` (gym-aloha's ``vx300s_<side>`` arm).
    """

    def __init__(self, model: Any, side: str) -> None:
        import mujoco

        self.model = model
        joint_ids = [
            mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"vx300s_{side}/{j}") for j in ARM_JOINTS
        ]
        if min(joint_ids) < 0:
            raise ValueError(f"the model has no vx300s_{side} arm: is this gym-aloha's scene?")
        self.qpos_adr = np.array([model.jnt_qposadr[i] for i in joint_ids])
        self.dof_adr = np.array([model.jnt_dofadr[i] for i in joint_ids])
        self.lower, self.upper = model.jnt_range[joint_ids, 0].copy(), model.jnt_range[joint_ids, 1].copy()
        self.body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"vx300s_{side}/gripper_link")
        by_joint = {int(model.actuator_trnid[a, 0]): a for a in range(model.nu)}
        self.stiffness = np.array([model.actuator_gainprm[by_joint[j], 0] for j in joint_ids])
        self._jac_pos = np.zeros((3, model.nv))
        self._jac_rot = np.zeros((3, model.nv))

    def tool_pose(self, data: Any) -> tuple[np.ndarray, np.ndarray]:
        """World position (3,) and rotation (3, 3) of the tool point in ``data`` (positions as they are)."""
        rot = data.xmat[self.body].reshape(3, 3)
        return data.xpos[self.body] + rot @ TOOL_POINT, rot

    def solve(
        self, scratch: Any, start: np.ndarray, position: np.ndarray, rotation: np.ndarray,
        iterations: int = 50, damping: float = 0.02, rotation_weight: float = 0.3,
    ) -> np.ndarray:  # fmt: skip
        """Joint angles (6,) that put the tool at ``position`` / ``rotation``, from ``start`` (6,).

        ``scratch`` is a ``mujoco.MjData`` holding the scene's current state; only this arm's joints
        are changed in it. Damped least squares on the 6x6 Jacobian, clipped to the joint ranges.
        """
        import mujoco

        q = start.copy()
        for _ in range(iterations):
            scratch.qpos[self.qpos_adr] = q
            mujoco.mj_kinematics(self.model, scratch)
            mujoco.mj_comPos(self.model, scratch)
            point, rot = self.tool_pose(scratch)
            rot_error = 0.5 * sum(np.cross(rot[:, i], rotation[:, i]) for i in range(3))
            error = np.concatenate([position - point, rotation_weight * rot_error])
            if np.linalg.norm(error) < 1e-5:
                break
            mujoco.mj_jac(self.model, scratch, self._jac_pos, self._jac_rot, point, self.body)
            jac = np.vstack(
                [self._jac_pos[:, self.dof_adr], rotation_weight * self._jac_rot[:, self.dof_adr]]
            )
            step = jac.T @ np.linalg.solve(jac @ jac.T + damping**2 * np.eye(6), error)
            q = np.clip(q + step, self.lower, self.upper)
        return q

    def command(self, scratch: Any, q: np.ndarray) -> np.ndarray:
        """The actuator targets (6,) that hold the arm at ``q``: ``q`` + bias force / stiffness, at rest."""
        import mujoco

        scratch.qpos[self.qpos_adr] = q
        scratch.qvel[:] = 0.0
        mujoco.mj_forward(self.model, scratch)
        return q + scratch.qfrc_bias[self.dof_adr] / self.stiffness


class Waypoints:
    """One arm's plan: ``(step, position, rotation, gripper)`` rows, interpolated in between.

    Positions interpolate linearly, rotations by slerp, the gripper (0 closed, 1 open) linearly. A
    position may be a callable returning it, read at every step (a target that follows an object).
    """

    def __init__(self, rows: list[tuple[int, Target, np.ndarray, float]]) -> None:
        self.rows = rows
        self.steps = np.array([r[0] for r in rows], dtype=float)
        if np.any(np.diff(self.steps) <= 0):
            raise ValueError(f"waypoint steps must increase, got {self.steps.tolist()}")
        self.slerp = Slerp(self.steps, Rotation.from_matrix(np.array([r[2] for r in rows])))
        self.gripper = np.array([r[3] for r in rows], dtype=float)

    def at(self, step: float) -> tuple[np.ndarray, np.ndarray, float]:
        """Position (3,), rotation (3, 3) and gripper command at ``step`` (held after the last row)."""
        t = float(np.clip(step, self.steps[0], self.steps[-1]))
        k = min(max(int(np.searchsorted(self.steps, t, side="right")) - 1, 0), len(self.steps) - 2)
        (t0, a, _, _), (t1, b, _, _) = self.rows[k], self.rows[k + 1]
        pa, pb = (np.asarray(p() if callable(p) else p, dtype=float) for p in (a, b))
        s = (t - t0) / (t1 - t0)
        return (
            pa + s * (pb - pa),
            self.slerp([t]).as_matrix()[0],
            float(np.interp(t, self.steps, self.gripper)),
        )


class AlohaExpert:
    """The shared loop: plan at the first step after a reset, then IK every step (:meth:`get_action`).

    The recorder calls ``reset()``, ``attach(physics)`` (gym-aloha's dm_control physics) and then
    ``get_action(raw_obs)`` once per step; ``raw_obs`` is not used (the expert reads the simulator).
    """

    def __init__(self) -> None:
        self.physics: Any = None
        self.step = 0

    def reset(self) -> None:
        self.step = 0
        self.plans: tuple[Waypoints, Waypoints] | None = None

    def attach(self, physics: Any) -> None:
        import mujoco

        self.physics = physics
        model = physics.model.ptr
        self.arms = (ArmController(model, "left"), ArmController(model, "right"))
        self.scratch = mujoco.MjData(model)
        self.joints = [physics.data.ptr.qpos[arm.qpos_adr].copy() for arm in self.arms]
        self.reset()

    def body_position(self, name: str) -> np.ndarray:
        """World position (3,) of a body, now (a copy)."""
        return self.physics.named.data.xpos[name].copy()

    def plan(self) -> tuple[Waypoints, Waypoints]:
        """The (left, right) waypoints of this episode, from the scene at its first step."""
        raise NotImplementedError

    def get_action(self, raw_obs: Any = None) -> np.ndarray:
        """The 14-d action of this step: per arm 6 joint targets and the gripper command."""
        if self.physics is None:
            raise RuntimeError("attach(physics) the expert to gym-aloha's physics before asking for actions")
        data = self.physics.data.ptr
        if self.plans is None:
            self.plans = self.plan()
        self.step += 1
        action = []
        for i, (arm, plan) in enumerate(zip(self.arms, self.plans, strict=True)):
            self.scratch.qpos[:] = data.qpos
            position, rotation, gripper = plan.at(self.step)
            self.joints[i] = arm.solve(self.scratch, self.joints[i], position, rotation)
            action += [*arm.command(self.scratch, self.joints[i]), gripper]
        return np.asarray(action, dtype=np.float32)

    def tool(self, side: int) -> np.ndarray:
        return self.arms[side].tool_pose(self.physics.data.ptr)[0]


class AlohaTransferCubeExpert(AlohaExpert):
    """Right hand picks the cube from above and lifts it to the middle; the left hand, level and open
    just wider than the cube, comes from the left to the cube where it hangs and closes on it."""

    meet = np.array([0.0, 0.5, 0.25])
    left_opening = 0.35  # normalised: fingers 3 cm from the centre each, the cube is 2 cm
    left_height = (
        -0.006
    )  # m, the left tool's height over the cube's centre at the handover (30/30 seeds; 0: 27/30)
    follow_limit = 0.05  # m: the left hand follows the cube this far from where the plan put it, no further

    def plan(self) -> tuple[Waypoints, Waypoints]:
        cube = self.body_position("box")
        cube[2] = 0.02  # resting on the table (it starts 3 cm above and drops)
        left0, left_rot0 = self.arms[0].tool_pose(self.physics.data.ptr)
        right0, right_rot0 = self.arms[1].tool_pose(self.physics.data.ptr)
        down, level = tool_down(-1.0), tool_level(1.0)
        hold = self.meet + [0.01, 0.0, 0.01]
        right = Waypoints([
            (0, right0, right_rot0, 1.0), (60, cube + [0, 0, 0.12], down, 1.0), (100, cube + [0, 0, 0.01], down, 1.0),
            (120, cube + [0, 0, 0.01], down, 0.0), (180, hold, down, 0.0), (255, hold, down, 0.0),
            (270, hold, down, 1.0), (310, hold + [0.04, 0, 0.11], down, 1.0),
        ])  # fmt: skip

        planned = hold - [0.0, 0.0, 0.04]  # the cube hangs 4 cm below the right tool

        def near_cube(offset: list[float]) -> Callable[[], np.ndarray]:
            def target() -> np.ndarray:  # the cube where it is, unless it fell out of reach
                shift = self.body_position("box") - planned
                norm = float(np.linalg.norm(shift))
                if norm > self.follow_limit:
                    shift *= self.follow_limit / norm
                return planned + shift + np.asarray(offset) + [0.0, 0.0, self.left_height]

            return target

        g = self.left_opening
        left = Waypoints([
            (0, left0, left_rot0, 1.0), (120, self.meet + [-0.15, 0, -0.03], level, g),
            (190, near_cube([-0.12, 0, 0]), level, g), (230, near_cube([-0.005, 0, 0]), level, g),
            (245, near_cube([-0.005, 0, 0]), level, 0.0), (400, near_cube([-0.005, 0, 0]), level, 0.0),
        ])  # fmt: skip
        return left, right


class AlohaInsertionExpert(AlohaExpert):
    """Both hands pick from above (the right the peg 3 cm right of its centre, the left the socket 3 cm
    left of its centre), lift them level to the middle, and the right hand slides the peg along -x into the
    socket, steered by where the peg and the socket actually are."""

    socket_meet = np.array([-0.06, 0.5, 0.20])
    max_correction = 0.25  # m: a plan that follows the objects never asks for a jump larger than this

    def plan(self) -> tuple[Waypoints, Waypoints]:
        peg, socket = self.body_position("peg"), self.body_position("socket")
        left0, left_rot0 = self.arms[0].tool_pose(self.physics.data.ptr)
        right0, right_rot0 = self.arms[1].tool_pose(self.physics.data.ptr)
        grasp_peg = np.array([peg[0] + 0.03, peg[1], 0.055])  # fingertips at the table, the peg is 2 cm
        grasp_socket = np.array([socket[0] - 0.03, socket[1], 0.065])
        down_right, down_left = tool_down(-1.0), tool_down(1.0)

        def peg_at(offset: list[float]) -> Callable[[], np.ndarray]:
            """Where the right tool must be for the peg's centre to be at socket + offset, now."""

            def target() -> np.ndarray:
                move = self.body_position("socket") + np.asarray(offset) - self.body_position("peg")
                norm = float(np.linalg.norm(move))
                if norm > self.max_correction:
                    move *= self.max_correction / norm
                return self.tool(1) + move

            return target

        right = Waypoints([
            (0, right0, right_rot0, 1.0), (60, grasp_peg + [0, 0, 0.08], down_right, 1.0),
            (95, grasp_peg, down_right, 1.0), (110, grasp_peg, down_right, 0.0), (140, grasp_peg, down_right, 0.0),
            (190, self.socket_meet + [0.20, 0, 0], down_right, 0.0), (230, peg_at([0.16, 0, 0]), down_right, 0.0),
            (280, peg_at([0.085, 0, 0]), down_right, 0.0), (400, peg_at([0.07, 0, 0]), down_right, 0.0),
        ])  # fmt: skip
        hold = self.socket_meet + [-0.03, 0, 0]
        left = Waypoints([
            (0, left0, left_rot0, 1.0), (60, grasp_socket + [0, 0, 0.08], down_left, 1.0),
            (95, grasp_socket, down_left, 1.0), (110, grasp_socket, down_left, 0.0),
            (140, grasp_socket, down_left, 0.0), (190, hold, down_left, 0.0), (400, hold, down_left, 0.0),
        ])  # fmt: skip
        return left, right


ALOHA_EXPERTS: dict[str, type[AlohaExpert]] = {
    "AlohaTransferCube-v0": AlohaTransferCubeExpert,
    "AlohaInsertion-v0": AlohaInsertionExpert,
}
"""The scripted expert of each gym-aloha task (LeRobot's ``--env.task`` names)."""
