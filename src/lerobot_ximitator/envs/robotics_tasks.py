"""Adroit and Fetch task tables (gymnasium-robotics), shared by the envs, the recorder and the converter.

Pure Python on purpose, like :mod:`.tasks`: the ``x_adroit`` / ``x_fetch`` EnvConfigs validate
``--env.task`` and size their features from these tables without importing mujoco.

Per task: the gymnasium-robotics id, the frames whose poses form ``observation.object_pose``, the action
size, the step cap, the key of ``info`` that says success, and a language description. Measured on
gymnasium-robotics 1.4.2 (``tests/test_x_robotics_env.py`` loads every model and checks the names).
"""

from __future__ import annotations

from dataclasses import dataclass

from lerobot_ximitator.observation.scene import TargetSpec

ROBOTICS_FAMILIES: tuple[str, ...] = ("adroit", "fetch")

FAMILY_FPS: dict[str, int] = {"adroit": 100, "fetch": 25}
"""Control rate: Adroit steps 5 x 2 ms (100 Hz), Fetch 20 x 2 ms (25 Hz)."""

FAMILY_ROBOT: dict[str, str] = {"adroit": "adroit_hand", "fetch": "fetch"}
"""``robot_type`` of the recorded datasets."""


@dataclass(frozen=True)
class RoboticsTask:
    """One gymnasium-robotics task as the ``x_adroit`` / ``x_fetch`` envs use it.

    Attributes:
        family: ``adroit`` or ``fetch``.
        name: the short name given to ``--env.task`` (``door``, ``push``, ...).
        env_id: the gymnasium id (``AdroitHandDoor-v1``).
        targets: frames whose world poses form ``object_pose`` (9 numbers each), in order.
        action_dim: size of the action (Adroit: one position target per actuated joint, in [-1, 1];
            Fetch: gripper displacement dx, dy, dz (x 5 cm) and finger command, in [-1, 1]).
        episode_length: step cap (gymnasium-robotics' ``max_episode_steps``).
        success_key: key of the env's ``info`` that holds success.
        description: language description (the dataset ``task`` string).
        arm_joints: Adroit: the arm joints actuated before the 24 hand joints (the first action entries).
    """

    family: str
    name: str
    env_id: str
    targets: tuple[TargetSpec, ...]
    action_dim: int
    episode_length: int
    success_key: str
    description: str
    arm_joints: tuple[str, ...] = ()

    @property
    def action_names(self) -> list[str]:
        """Names of the action entries: Adroit the actuated joints, Fetch ``dx, dy, dz, gripper``."""
        if self.family == "fetch":
            return ["dx", "dy", "dz", "gripper"]
        from lerobot_ximitator.observation.presets import ADROIT_HAND_JOINTS

        return [*self.arm_joints, *ADROIT_HAND_JOINTS]

    @property
    def num_targets(self) -> int:
        """n, the number of target objects; ``object_pose`` has 9n entries."""
        return len(self.targets)


def _adroit(
    name: str, env: str, targets: tuple[TargetSpec, ...], arm: tuple[str, ...], text: str
) -> RoboticsTask:
    # Actions: one per actuated joint, the arm's then the 24 of the hand.
    return RoboticsTask(
        "adroit", name, f"AdroitHand{env}-v1", targets, len(arm) + 24, 200, "success", text, arm
    )


def _fetch(name: str, env: str, text: str) -> RoboticsTask:
    return RoboticsTask(
        "fetch", name, f"Fetch{env}-v4", (TargetSpec("body", "object0"),), 4, 50, "is_success", text
    )


ROBOTICS_TASKS: dict[str, dict[str, RoboticsTask]] = {
    "adroit": {
        # The latch body carries the handle (site S_handle); it turns with the latch and swings with the door.
        "door": _adroit(
            "door",
            "Door",
            (TargetSpec("body", "latch"),),
            ("ARTz", "ARRx", "ARRy", "ARRz"),
            "Open the door by turning its latch",
        ),
        "hammer": _adroit(
            "hammer",
            "Hammer",
            (TargetSpec("body", "Object"), TargetSpec("body", "nail")),
            ("ARRx", "ARRy"),
            "Pick up the hammer and drive the nail into the board",
        ),
        "pen": _adroit(
            "pen", "Pen", (TargetSpec("body", "Object"),), (), "Rotate the pen to the target orientation"
        ),
        "relocate": _adroit(
            "relocate",
            "Relocate",
            (TargetSpec("body", "Object"),),
            ("ARTx", "ARTy", "ARTz", "ARRx", "ARRy", "ARRz"),
            "Move the ball to the target",
        ),
    },
    "fetch": {
        "push": _fetch("push", "Push", "Push the block to the red target"),
        "pick_and_place": _fetch(
            "pick_and_place", "PickAndPlace", "Pick up the block and place it at the red target"
        ),
        # FetchSlide is left out: its puck and goal lie beyond this crop box (a table twice as long).
    },
}


def robotics_task(family: str, task: str) -> RoboticsTask:
    """The table entry of ``task`` (its short name or its gymnasium id) in ``family``; ValueError if unknown."""
    if family not in ROBOTICS_TASKS:
        raise ValueError(f"Unknown env family {family!r}; choose one of {list(ROBOTICS_FAMILIES)}")
    table = ROBOTICS_TASKS[family]
    name = task.strip()
    for spec in table.values():
        if name in (spec.name, spec.env_id):
            return spec
    raise ValueError(
        f"Task {task!r} is not an x_{family} task; choose one of {list(table)} "
        f"(or their gymnasium ids {[t.env_id for t in table.values()]})."
    )


def robotics_tasks(family: str, spec: str | list[str] | tuple[str, ...]) -> list[RoboticsTask]:
    """A task or a comma-separated list of tasks of ``family`` -> their table entries, in order, unique."""
    items = spec.split(",") if isinstance(spec, str) else list(spec)
    items = [s.strip() for s in items if s and s.strip()]
    if not items:
        raise ValueError(f"No {family} task given: pass e.g. --env.task={next(iter(ROBOTICS_TASKS[family]))}")
    out: dict[str, RoboticsTask] = {}
    for item in items:
        t = robotics_task(family, item)
        out.setdefault(t.name, t)
    return list(out.values())
