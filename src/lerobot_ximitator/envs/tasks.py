"""MetaWorld v3 task tables shared by the observation builder, the x_metaworld env and the recorder.

Pure Python on purpose: importing this module must not import mujoco or metaworld, so the
``x_metaworld`` EnvConfig (which needs the task list to validate ``--env.task``) stays cheap.

What lives here:

* :data:`XMETAWORLD_FPS` - the control rate of every MetaWorld env (``timestep 0.0025 s x frame_skip 5``
  = 80 Hz), used both as the eval env's ``fps`` / ``metadata["render_fps"]`` and as the recorder's
  dataset ``fps``. One constant, so they cannot disagree.
* :data:`TASK_TARGETS` - per task, the MuJoCo frames whose poses form ``object_pose`` (9 numbers each).
* difficulty groups, language descriptions and scripted-expert class names (read from LeRobot's own
  ``metaworld_config.json`` so the groups match ``--env.type=metaworld``; a small fallback is built in).
"""

from __future__ import annotations

import json
from importlib import resources

from lerobot_ximitator.observation.scene import TargetSpec

XMETAWORLD_FPS: int = 80
"""Frames per second of recordings and of the eval env: one MetaWorld ``step`` is 5 x 2.5 ms = 12.5 ms."""

DEFAULT_EPISODE_LENGTH: int = 200
"""Default step cap per episode (2.5 s at 80 fps); scripted experts finish most tasks in 40-130 steps."""

_EPISODE_LENGTH_OVERRIDES: dict[str, int] = {
    # Measured with the scripted experts over seeds 0-9: slowest successful episode 209 / 248 / 342 steps.
    "bin-picking-v3": 300,
    "peg-insert-side-v3": 300,
    "push-back-v3": 400,
}


def _b(name: str) -> TargetSpec:
    return TargetSpec("body", name)


# The manipulated object / articulated part of every task, verified by loading each env (see
# docs/metaworld.md). Two entries where two things move: stick + box, hammer + nail.
TASK_TARGETS: dict[str, tuple[TargetSpec, ...]] = {
    "assembly-v3": (_b("RoundNut"),),
    "basketball-v3": (_b("bsktball"),),
    "bin-picking-v3": (_b("obj"),),
    "box-close-v3": (_b("boxbodytop"),),
    "button-press-topdown-v3": (_b("button"),),
    "button-press-topdown-wall-v3": (_b("button"),),
    "button-press-v3": (_b("button"),),
    "button-press-wall-v3": (_b("button"),),
    "coffee-button-v3": (_b("cmbutton"),),
    "coffee-pull-v3": (_b("obj"),),
    "coffee-push-v3": (_b("obj"),),
    "dial-turn-v3": (TargetSpec("joint", "knob_Joint_1"),),
    "disassemble-v3": (_b("RoundNut"),),
    "door-close-v3": (_b("door_link"),),
    "door-lock-v3": (_b("lock_link"),),
    "door-open-v3": (_b("door_link"),),
    "door-unlock-v3": (_b("lock_link"),),
    "drawer-close-v3": (_b("drawer_link"),),
    "drawer-open-v3": (_b("drawer_link"),),
    "faucet-close-v3": (_b("faucet_link2"),),
    "faucet-open-v3": (_b("faucet_link2"),),
    "hammer-v3": (_b("hammerbody"), _b("nail_link")),
    "hand-insert-v3": (_b("obj"),),
    "handle-press-side-v3": (_b("handle_link"),),
    "handle-press-v3": (_b("handle_link"),),
    "handle-pull-side-v3": (_b("handle_link"),),
    "handle-pull-v3": (_b("handle_link"),),
    "lever-pull-v3": (_b("lever_link1"),),
    "peg-insert-side-v3": (_b("peg"),),
    "peg-unplug-side-v3": (_b("plug1"),),
    "pick-out-of-hole-v3": (_b("obj"),),
    "pick-place-v3": (_b("obj"),),
    "pick-place-wall-v3": (_b("obj"),),
    "plate-slide-back-side-v3": (TargetSpec("geom", "puck"),),
    "plate-slide-back-v3": (TargetSpec("geom", "puck"),),
    "plate-slide-side-v3": (TargetSpec("geom", "puck"),),
    "plate-slide-v3": (TargetSpec("geom", "puck"),),
    "push-back-v3": (_b("obj"),),
    "push-v3": (_b("obj"),),
    "push-wall-v3": (_b("obj"),),
    # Reach has nothing to manipulate: the target is the (static, per-episode random) goal site.
    "reach-v3": (TargetSpec("site", "goal"),),
    "reach-wall-v3": (TargetSpec("site", "goal"),),
    "shelf-place-v3": (_b("obj"),),
    "soccer-v3": (_b("soccer_ball"),),
    "stick-pull-v3": (_b("stick"), TargetSpec("joint", "obj_slidex")),
    "stick-push-v3": (_b("stick"), TargetSpec("joint", "obj_slidex")),
    "sweep-into-v3": (_b("obj"),),
    "sweep-v3": (_b("obj"),),
    "window-close-v3": (_b("windowb_a"),),
    "window-open-v3": (_b("windowb_a"),),
}

SUPPORTED_TASKS: tuple[str, ...] = tuple(sorted(TASK_TARGETS))


def _load_lerobot_metaworld_tables() -> dict:
    """LeRobot 0.6.1 ships ``lerobot/envs/metaworld_config.json``; read it without importing metaworld."""
    try:
        text = resources.files("lerobot.envs").joinpath("metaworld_config.json").read_text()
        return json.loads(text)
    except (ModuleNotFoundError, FileNotFoundError, json.JSONDecodeError):
        return {}


_LEROBOT_TABLES = _load_lerobot_metaworld_tables()

DIFFICULTY_TO_TASKS: dict[str, list[str]] = _LEROBOT_TABLES.get("DIFFICULTY_TO_TASKS") or {
    "hard": [
        "assembly-v3",
        "hand-insert-v3",
        "pick-out-of-hole-v3",
        "pick-place-v3",
        "push-v3",
        "push-back-v3",
    ],
    "very_hard": ["shelf-place-v3", "disassemble-v3", "stick-pull-v3", "stick-push-v3", "pick-place-wall-v3"],
}
"""Difficulty groups (``easy``, ``medium``, ``hard``, ``very_hard``) as in LeRobot's metaworld env."""

_DESCRIPTIONS: dict[str, str] = _LEROBOT_TABLES.get("TASK_DESCRIPTIONS", {})
_POLICY_NAMES: dict[str, str] = _LEROBOT_TABLES.get("TASK_POLICY_MAPPING", {})


def unsupported_task_error(task: str) -> ValueError:
    """The one error every entry point raises for a task missing from :data:`TASK_TARGETS`."""
    return ValueError(
        f"Task {task!r} is not supported by x_metaworld (no target-object table entry). Supported tasks "
        f"(MetaWorld v3 names): {', '.join(SUPPORTED_TASKS)}. Difficulty groups: {', '.join(DIFFICULTY_TO_TASKS)}."
    )


def check_task(task: str) -> str:
    """Return ``task`` (a ``metaworld-`` prefix is stripped) or raise :func:`unsupported_task_error`."""
    name = task.strip().removeprefix("metaworld-")
    if name not in TASK_TARGETS:
        raise unsupported_task_error(task)
    return name


def resolve_tasks(spec: str | list[str] | tuple[str, ...]) -> dict[str, list[str]]:
    """Expand a task spec into ``{group: [task, ...]}`` (the shape lerobot-eval's multi-task path uses).

    ``spec`` is a task (``"assembly-v3"``), a difficulty group (``"hard"``), or a comma-separated
    string / list mixing both. A plain task forms its own group named after the task.
    Raises ValueError for unknown names.
    """
    items = spec.split(",") if isinstance(spec, str) else list(spec)
    items = [s.strip() for s in items if s and s.strip()]
    if not items:
        raise ValueError("No MetaWorld task given: pass e.g. --env.task=assembly-v3 or --env.task=hard.")
    out: dict[str, list[str]] = {}
    for item in items:
        if item in DIFFICULTY_TO_TASKS:
            out[item] = [check_task(t) for t in DIFFICULTY_TO_TASKS[item]]
        else:
            name = check_task(item)
            out[name] = [name]
    return out


def flat_tasks(spec: str | list[str] | tuple[str, ...]) -> list[str]:
    """:func:`resolve_tasks` flattened to a list of unique task names, in order."""
    seen: dict[str, None] = {}
    for tasks in resolve_tasks(spec).values():
        for t in tasks:
            seen.setdefault(t, None)
    return list(seen)


def task_description(task: str) -> str:
    """Language description of a task (LeRobot's text), used as the dataset ``task`` string."""
    name = check_task(task)
    return _DESCRIPTIONS.get(name, name.removesuffix("-v3").replace("-", " "))


def expert_policy_name(task: str) -> str:
    """Class name of the scripted expert in ``metaworld.policies`` (e.g. ``SawyerAssemblyV3Policy``)."""
    name = check_task(task)
    if name in _POLICY_NAMES:
        return _POLICY_NAMES[name]
    camel = "".join(part.capitalize() for part in name.removesuffix("-v3").split("-"))
    return f"Sawyer{camel}V3Policy"


def default_episode_length(task: str) -> int:
    """Step cap for ``task``: :data:`DEFAULT_EPISODE_LENGTH` unless its expert needs longer."""
    return _EPISODE_LENGTH_OVERRIDES.get(check_task(task), DEFAULT_EPISODE_LENGTH)


def num_targets(task: str) -> int:
    """Number of target objects ``n`` of a task; ``object_pose`` has ``9 * n`` entries."""
    return len(TASK_TARGETS[check_task(task)])
