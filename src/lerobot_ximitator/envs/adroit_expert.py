"""A scripted expert for Adroit door (``x_adroit`` task ``door``), used by the recorder.

The Adroit hand's arm has four position-controlled joints: ``ARTz`` slides the forearm towards the door
(world +y), ``ARRx``, ``ARRy`` and ``ARRz`` tilt, swing and roll it. The door opens towards the hand
once its latch is turned: the handle is a horizontal lever (site ``S_handle``) on the latch shaft, and
``info["success"]`` holds while the hinge is open beyond 1.35 rad. The expert, in phases timed by
step (Adroit runs at 100 Hz, 200 steps):

1. approach (steps 0-19): the palm to 12 cm in front of and 8 cm above the lever, hand open;
2. reach (20-34): the palm just behind and above the lever, so the fingers can curl over it;
3. grasp (35-44): close the fingers and the thumb round the lever;
4. turn (45-64): roll the forearm by 2.1 rad (``ARRz``), which turns the latch open;
5. pull (65-): each step move the grasp site 10 cm along the door's arc (tangent to the circle about
   the hinge); once the hinge passes 0.9 rad, let go, draw the forearm back and roll it back by
   0.7 rad, which flings the door past 1.35 rad.

Arm targets come from damped least-squares inverse kinematics on a scratch copy of the env's own MuJoCo
model (position of the grasp site ``S_grasp`` only). The arm's actuators are affine servos whose bias is
weaker than their gain (``ctrl`` c holds the joint at ``c * gain / -bias``), so the expert sends the
target scaled by that ratio plus a proportional correction. The expert reads the simulator's state
(``attach``), as MetaWorld's experts read privileged object positions: it is a demonstrator, not a
policy. Measured: it opens the door on 189 of 200 reset seeds (``benchmarks/results/robotics_recorders.txt``);
the recorder keeps only the successful episodes.
"""

from __future__ import annotations

from typing import Any

import numpy as np

ARM_JOINTS = ("ARTz", "ARRx", "ARRy", "ARRz")
"""The door task's arm joints, in actuator order (the first four actions)."""

_HAND_GRASP = {"THJ4": 0.8, "THJ3": 1.1, "THJ0": -0.6}
"""Thumb joint targets (rad) of the closed hand; fingers flex their three ``J2, J1, J0`` joints by 1.4 rad."""


class AdroitDoorExpert:
    """Opens the Adroit door (see the module docstring). Call :meth:`reset` then :meth:`attach` per episode.

    Attributes (all in world metres or radians):
        approach_offset: grasp-site target relative to the lever's site for phase 1.
        grasp_offset: the same for phases 2-4 (behind, towards the latch shaft, and a little below).
        roll: forearm roll added in phase 4.
        pull_step: distance along the door's arc per step in phase 5 (the servo lags far behind it).
        release_angle: hinge angle at which the hand lets go.
        release_motion: arm target change at release (``ARTz, ARRx, ARRy, ARRz``).
        schedule: first steps of phases 2, 3, 4 and 5.
    """

    approach_offset = (0.0, -0.12, 0.08)
    grasp_offset = (-0.05, -0.03, -0.02)
    roll = 2.1
    pull_step = 0.10
    release_angle = 0.9
    release_motion = (-0.3, 0.0, 0.0, -0.7)
    schedule = (20, 35, 45, 65)

    def __init__(self) -> None:
        self.sim: Any = None
        self.reset()

    def reset(self) -> None:
        """Start a new episode (the plan is made at the first action, from the door's new placement)."""
        self._t = 0
        self._plan: tuple[np.ndarray, np.ndarray] | None = None
        self._released: np.ndarray | None = None

    def attach(self, sim: Any) -> None:
        """Steer ``sim``, the gymnasium-robotics ``AdroitHandDoor`` env (unwrapped), from now on."""
        import mujoco

        if sim is not self.sim:
            self.sim = sim
            m = sim.model
            self._scratch = mujoco.MjData(m)
            joint = [m.joint(name) for name in ARM_JOINTS]
            self._qpos = np.array([int(j.qposadr[0]) for j in joint])
            self._dof = np.array([int(j.dofadr[0]) for j in joint])
            self._range = np.array([m.jnt_range[j.id] for j in joint])
            arm_act = [m.actuator(f"A_{name}").id for name in ARM_JOINTS]
            self._servo_ratio = -m.actuator_biasprm[arm_act, 1] / m.actuator_gainprm[arm_act, 0]
            self._grasp_site = m.site("S_grasp").id
            self._handle_site = m.site("S_handle").id
            self._hinge = m.joint("door_hinge").id
            self._hand = np.zeros(m.nu)
            for i in range(len(ARM_JOINTS), m.nu):
                name = m.actuator(i).name.removeprefix("A_")
                if name[0] in "FMRL" and name[-2:] in ("J2", "J1", "J0"):
                    self._hand[i] = 1.4
                self._hand[i] = _HAND_GRASP.get(name, self._hand[i])

    def _ik(self, target: np.ndarray, q0: np.ndarray, joints: int = 4, iters: int = 60) -> np.ndarray:
        """Arm joint values (4,) that put the grasp site at ``target`` (3,), starting from full qpos ``q0``."""
        import mujoco

        m, scratch = self.sim.model, self._scratch
        q = q0.copy()
        cols, rows = self._dof[:joints], self._qpos[:joints]
        jacp = np.zeros((3, m.nv))
        for _ in range(iters):
            scratch.qpos[:] = q
            mujoco.mj_kinematics(m, scratch)
            mujoco.mj_comPos(m, scratch)
            err = target - scratch.site_xpos[self._grasp_site]
            mujoco.mj_jacSite(m, scratch, jacp, None, self._grasp_site)
            jac = jacp[:, cols]
            q[rows] += jac.T @ np.linalg.solve(jac @ jac.T + 1e-4 * np.eye(3), err)
            q[rows] = np.clip(q[rows], self._range[:joints, 0], self._range[:joints, 1])
        return q[self._qpos].copy()

    def get_action(self, obs: Any = None) -> np.ndarray:
        """The next action (28,) in [-1, 1]; ``obs`` (the env's own observation) is not needed."""
        if self.sim is None:
            raise RuntimeError("AdroitDoorExpert.attach(sim) must be called before get_action")
        d = self.sim.data
        t, (t_reach, t_grasp, t_turn, t_pull) = self._t, self.schedule
        if self._plan is None:
            handle = d.site_xpos[self._handle_site].copy()
            above = self._ik(handle + self.approach_offset, d.qpos)
            q = d.qpos.copy()
            q[self._qpos] = above
            self._plan = (above, self._ik(handle + self.grasp_offset, q))
        above, at_lever = self._plan
        closed = t >= t_grasp
        if t < t_reach:
            arm = above
        elif t < t_turn:
            arm = at_lever
        elif t < t_pull:
            arm = at_lever.copy()
            arm[3] += self.roll * min(1.0, (t - t_turn) / 15)
        elif self._released is not None or d.qpos[self._hinge] > self.release_angle:
            if self._released is None:
                self._released = d.qpos[self._qpos] + self.release_motion
            arm, closed = self._released, False
        else:
            # Along the arc: tangent to the circle the lever's site draws about the hinge axis.
            radius = d.site_xpos[self._handle_site] - d.xanchor[self._hinge]
            tangent = np.cross(d.xaxis[self._hinge], radius)
            tangent[2] = 0.0
            tangent /= np.linalg.norm(tangent) + 1e-9
            target = d.site_xpos[self._grasp_site] + self.pull_step * tangent
            arm = self._ik(target, d.qpos, joints=3, iters=10)
            arm[3] = at_lever[3] + self.roll
        self._t += 1
        targets = self._hand * float(closed)
        q_arm = d.qpos[self._qpos]
        targets[: len(ARM_JOINTS)] = self._servo_ratio * arm + (arm - q_arm)
        return np.clip((targets - self.sim.act_mean) / self.sim.act_rng, -1.0, 1.0).astype(np.float32)
