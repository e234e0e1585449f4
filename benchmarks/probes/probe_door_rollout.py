"""How a door-open episode goes in closed loop: the door's angle and the hand's distance to the handle per step.

MetaWorld's shaped reward (``max_rewards`` in ``eval_info.json``) cannot say how far a door turned: its
grasp term alone reaches 2.3 with the door shut. This runs a cell's evaluation again, the stock
``lerobot-eval`` with the runner's arguments (the same env seeds from 1000, batch of 5, ``--seed=1000``),
in one process (``--eval.use_async_envs=false``: the same physics and policy batches, so the same
episodes), and logs from the simulator at every step the door joint's angle and the distance from the
hand (tcp) to the handle. It checks that its successes equal the cell's ``result.json``, so the logged
episodes are the cell's. Per episode:

- ``max_angle_deg`` and ``step_of_max``: how far the door turned, and when (episodes last 200 steps
  unless they succeed: the handle within 8 cm of its goal along x, reached near 80 degrees);
- ``onset_step``: the first step with the door past 2 degrees;
- ``hand_to_handle_cm`` at the step of the maximum angle and at the episode's last step, and
  ``min_hand_to_handle_cm`` over the episode: an episode that turned the door and then let go ends with
  the hand far from the handle; one that holds on and stalls ends with it near (the logged point is the
  handle's, so even a successful grip stays some 7 cm from it);
- ``off_expert_*``: how far the executed translation (action dims 0-2, clipped to [-1, 1]) lies from the
  action MetaWorld's scripted expert, which recorded the demos, would take in the same state (RMS over the
  three dims, averaged over steps), over the first chunk (steps 0-7, where an X- policy has no past yet),
  before the door's onset and from it on. On the demos' own states the policies are as close to the
  expert as each other (``probe_x_rise_phase.py``); here they are on the states they drive themselves into.

``--oracle=gt`` runs the cell's oracle evaluation instead (``lerobot-ximitator-pose-eval --oracle=gt``: the
simulator's past poses in place of the pose head's) and checks against the cell's ``oracle_successes``.

``--expert_drives`` steps the env with the expert's action throughout (the policy's is only logged);
``--expert_first_steps=S --expert_scale=s`` only for the first S steps, its translation scaled by s, so
that every policy takes over at step S from one chosen state on the expert's path. In both, the
policy's history holds its own proposed actions, not the expert's executed ones. The series also log
the state (``hand_xyz``, ``handle_xyz``, ``gripper``) at every step, for ``door_state.py``.

Prints one JSON line per episode and a summary line; ``--out`` also writes the per-step series.

    MUJOCO_GL=egl OMP_NUM_THREADS=1 .venv/bin/python benchmarks/probes/probe_door_rollout.py \\
        <run>/cells/door-open-v3/x_rise/seed1
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from pathlib import Path

import numpy as np

from lerobot_ximitator.envs.families import MetaWorldFamily
from lerobot_ximitator.envs.x_metaworld import XMetaWorldEnv

EPISODES: list[dict] = []
_CURRENT: dict[int, dict | None] = {}  # id(env) -> the episode it is running
_EXPERT: dict[str, object] = {}  # task -> MetaWorld's scripted expert (stateless: a function of raw obs)


def _log(env: XMetaWorldEnv, raw: np.ndarray) -> None:
    episode = _CURRENT.get(id(env))
    if episode is None:
        return
    angle = -float(env.sim.data.joint("doorjoint").qpos[0])  # the door opens towards negative qpos
    episode["angle_deg"].append(round(float(np.degrees(angle)), 3))
    episode["hand_to_handle_cm"].append(round(100 * float(np.linalg.norm(raw[:3] - raw[4:7])), 2))
    # the state itself, for door_state.py: where the hand is (m, world frame), the handle, the fingers' opening
    episode["hand_xyz"].append([round(float(v), 5) for v in raw[:3]])
    episode["handle_xyz"].append([round(float(v), 5) for v in raw[4:7]])
    episode["gripper"].append(round(float(raw[3]), 4))


def _off_expert(env: XMetaWorldEnv, action: np.ndarray) -> np.ndarray | None:
    """Before a step: the RMS distance of the clipped action's translation from the expert's, logged;
    returns the expert's action (None outside an evaluation episode)."""
    episode = _CURRENT.get(id(env))
    if episode is None:
        return None
    if _EXPERT.get(env.task) is None:
        _EXPERT[env.task] = MetaWorldFamily().make_expert(env.task)
    expert = np.clip(np.asarray(_EXPERT[env.task].get_action(env.raw_obs), dtype=np.float64), -1.0, 1.0)
    gap = np.clip(action, -1.0, 1.0)[:3] - expert[:3]
    episode["off_expert"].append(round(float(np.sqrt(np.mean(gap**2))), 4))
    return expert


def _instrument(expert_drives: bool = False, expert_first_steps: int = 0, expert_scale: float = 1.0) -> None:
    reset_sim, step_sim = XMetaWorldEnv._reset_sim, XMetaWorldEnv._step_sim

    def logged_reset(self, seed):
        raw = reset_sim(self, seed)
        if seed is None:  # not an evaluation episode (lerobot resets every episode with its seed)
            _CURRENT[id(self)] = None
            return raw
        episode = {"seed": int(seed), "angle_deg": [], "hand_to_handle_cm": [], "off_expert": [],
                   "hand_xyz": [], "handle_xyz": [], "gripper": [], "success": False}  # fmt: skip
        EPISODES.append(episode)
        _CURRENT[id(self)] = episode
        _log(self, raw)
        return raw

    def logged_step(self, action):
        expert = _off_expert(self, action)
        if expert_drives and expert is not None:
            action = expert.astype(action.dtype)  # the policy proposes, the expert acts
        elif expert is not None and len(_CURRENT[id(self)]["off_expert"]) <= expert_first_steps:
            # the expert's first steps, its translation scaled: a chosen state at step expert_first_steps
            action = (expert * np.array([expert_scale] * 3 + [1.0])).astype(action.dtype)
        raw, reward, success = step_sim(self, action)
        _log(self, raw)
        episode = _CURRENT.get(id(self))
        if episode is not None:
            episode["success"] |= success
        return raw, reward, success

    XMetaWorldEnv._reset_sim, XMetaWorldEnv._step_sim = logged_reset, logged_step


def summarise(episode: dict) -> dict:
    angle, dist = np.asarray(episode["angle_deg"]), np.asarray(episode["hand_to_handle_cm"])
    peak = int(angle.argmax())
    moved = np.nonzero(angle > 2.0)[0]
    off = np.asarray(episode["off_expert"])  # off[t]: the action taken in the state logged at t
    onset = int(moved[0]) if len(moved) else len(off)
    return {
        "seed": episode["seed"],
        "success": episode["success"],
        "steps": len(angle) - 1,
        "max_angle_deg": round(float(angle.max()), 1),
        "step_of_max": peak,
        "onset_step": int(moved[0]) if len(moved) else None,
        "hand_to_handle_cm_at_max": round(float(dist[peak]), 1),
        "hand_to_handle_cm_last": round(float(dist[-1]), 1),
        "min_hand_to_handle_cm": round(float(dist.min()), 1),
        "off_expert_first_chunk": round(float(off[:8].mean()), 3),
        "off_expert_before_onset": round(float(off[:onset].mean()), 3) if onset > 0 else None,
        "off_expert_from_onset": round(float(off[onset:].mean()), 3) if onset < len(off) else None,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("cell", type=Path, help="<run>/cells/<task>/<variant>/seed<N> (train/ and result.json)")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--out", type=Path, help="write every episode's per-step series here (JSON)")
    ap.add_argument("--oracle", choices=["gt"], help="the oracle evaluation: the true past poses")
    ap.add_argument(
        "--expert_drives", action="store_true",
        help="step the env with the scripted expert's action; the policy's own is only logged (off_expert)",
    )  # fmt: skip
    ap.add_argument(
        "--base_query_chunks", type=int, default=0,
        help="an X- policy reads its first K chunks per episode with the no-past path (its base query): "
        "the policy option --policy.interaction.action_past_from_step=K * n_action_steps",
    )  # fmt: skip
    ap.add_argument(
        "--expert_first_steps", type=int, default=0,
        help="the scripted expert acts for the first S steps of each episode (the policy from then on), its "
        "translation scaled by --expert_scale: every policy starts step S from the same chosen state",
    )  # fmt: skip
    ap.add_argument("--expert_scale", type=float, default=1.0)
    args = ap.parse_args()

    _instrument(args.expert_drives, args.expert_first_steps, args.expert_scale)
    if args.oracle is None:
        from lerobot.scripts.lerobot_eval import main as evaluate
    else:
        from lerobot_ximitator.cli.pose_eval import main as evaluate

    pretrained = args.cell / "train" / "checkpoints" / "last" / "pretrained_model"
    task = json.loads((args.cell / "result.json").read_text())["task"]
    with tempfile.TemporaryDirectory() as tmp:
        sys.argv = ["lerobot-eval", f"--policy.path={pretrained}", "--policy.device=cpu",
                    "--env.type=x_metaworld", f"--env.task={task}", f"--eval.n_episodes={args.episodes}",
                    "--eval.batch_size=5", "--eval.use_async_envs=false", "--seed=1000",
                    f"--output_dir={tmp}/eval"]  # fmt: skip
        if args.base_query_chunks:
            k = json.loads((pretrained / "config.json").read_text())["n_action_steps"]
            sys.argv.append(f"--policy.interaction.action_past_from_step={args.base_query_chunks * k}")
        if args.oracle is not None:
            sys.argv.remove("--eval.use_async_envs=false")  # the pose eval runs its envs in process anyway
            sys.argv.append(f"--oracle={args.oracle}")
        evaluate()
    episodes = sorted(EPISODES, key=lambda e: e["seed"])
    rows = [summarise(e) for e in episodes]
    for row in rows:
        print(json.dumps(row))
    cell = json.loads((args.cell / "result.json").read_text())
    logged = [int(r["success"]) for r in rows]
    same = logged == cell["oracle_successes" if args.oracle else "successes"][: len(logged)]
    failed = [r for r in rows if not r["success"]]
    moved = [r for r in failed if r["onset_step"] is not None]
    summary = {
        "cell": str(args.cell), "oracle": args.oracle, "expert_drives": args.expert_drives,
        "base_query_chunks": args.base_query_chunks, "expert_first_steps": args.expert_first_steps,
        "expert_scale": args.expert_scale, "episodes": len(rows), "successes": sum(logged),
        "same_successes_as_the_cell": same, "failed": len(failed), "failed_door_moved": len(moved),
        "failed_moved_median_max_angle_deg": statistics.median(r["max_angle_deg"] for r in moved) if moved else None,
        "failed_moved_median_hand_to_handle_cm_last": (
            statistics.median(r["hand_to_handle_cm_last"] for r in moved) if moved else None),
        "failed_moved_median_steps_onset_to_max": (
            statistics.median(r["step_of_max"] - r["onset_step"] for r in moved) if moved else None),
        **{f"median_{k}": statistics.median(r[k] for r in rows if r[k] is not None)
           for k in ("off_expert_first_chunk", "off_expert_before_onset")},
        "succeeded_median_max_angle_deg": (
            statistics.median(r["max_angle_deg"] for r in rows if r["success"]) if sum(logged) else None),
    }  # fmt: skip
    print(json.dumps({"summary": summary}))
    if args.out is not None:
        args.out.write_text(json.dumps(episodes))
    if not same and not args.expert_drives and not args.base_query_chunks and not args.expert_first_steps:
        raise SystemExit(
            "the logged episodes' successes differ from the cell's result.json: not its episodes"
        )


if __name__ == "__main__":
    main()
