"""The stock ``lerobot-rollout`` loop on the simulated robot: steps per second and the time of a tick,
split into observation, depth step, policy, action (issue 23).

Each checkpoint runs LeRobot's own ``lerobot-rollout`` entry (``lerobot.scripts.lerobot_rollout.main``,
the same arguments as the command line, sync inference, episodic strategy) in a child process of
this script, with timers wrapped around the calls the loop makes:

- observation: ``XMetaWorldRobot.get_observation`` plus the MuJoCo render of colour (+ depth) and the
  state (``MujocoObservationBuilder.build``, which the robot runs right after each step)
- depth step: ``DepthToPointCloudStep.observation`` (unproject, crop, sample), inside the preprocessor
- policy: the policy's ``select_action`` (a new chunk every K ticks, a queue pop otherwise)
- inference, other: the rest of LeRobot's ``SyncInferenceEngine.get_action`` (frame to tensors, the
  other preprocessor steps, the postprocessor)
- action: ``XMetaWorldRobot.send_action`` without the render (the MetaWorld step)
- dataset: ``LeRobotDataset.add_frame`` (the rollout's recording)
- loop, other: the rest of a tick (``build_dataset_frame``, the action interpolator, telemetry); the
  loop's sleep to its ``--fps`` is not counted (``--fps=1000`` keeps it at zero).

Steps per second = ticks / the summed tick times; ticks that end an episode are left out. Two variants compare only within one run.

    MUJOCO_GL=egl .venv/bin/python benchmarks/bench_rollout.py \
        --checkpoint x_dp3=outputs/robot_chain/door-open-v3_x_dp3/train/checkpoints/last/pretrained_model \
        --checkpoint act=outputs/robot_chain/door-open-v3_act/train/checkpoints/last/pretrained_model \
        --out benchmarks/results/rollout_loop.txt
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

from bench_common import command, loadavg, machine

PARTS = ["observation", "depth step", "policy", "inference, other", "action", "dataset", "loop, other"]


def child(checkpoint: str, episodes: int, episode_length: int, robot_args: list[str], result: str) -> None:
    """Run lerobot-rollout in this process with timers; write the per-tick totals to ``result`` (JSON).

    A tick runs from one ``get_observation`` to the next. Ticks that end an episode (the robot's
    reset, LeRobot's ``save_episode`` with its video encoding) are left out, and the loop's sleep is
    taken out of every tick."""
    import lerobot.rollout.strategies.episodic as episodic
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.rollout.inference.sync import SyncInferenceEngine
    from lerobot.scripts import lerobot_rollout

    from lerobot_ximitator.depth_step import DepthToPointCloudStep
    from lerobot_ximitator.envs.sim_robot.x_metaworld_robot import XMetaWorldRobot
    from lerobot_ximitator.observation.builder import MujocoObservationBuilder

    totals: dict[str, float] = defaultdict(float)
    tick: dict[str, float] = defaultdict(float)  # the tick under way: raw timer sums
    state = {"start": None, "ticks": 0, "dropped": 0}

    def timed(name, fn):
        def wrapper(*args, **kwargs):
            t = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                tick[name] += time.perf_counter() - t

        return wrapper

    def close_tick(now: float) -> None:
        if state["start"] is None:
            return
        wall = now - state["start"] - tick["sleep"]
        if tick["boundary"]:
            state["dropped"] += 1
            return
        parts = {
            "observation": tick["get_observation"] + tick["render"],
            "depth step": tick["depth step"],
            "policy": tick["policy"],
            "inference, other": tick["inference"] - tick["policy"] - tick["depth step"],
            "action": tick["send_action"] - tick["render"],
            "dataset": tick["add_frame"],
        }
        parts["loop, other"] = wall - sum(parts.values())
        for k, v in parts.items():
            totals[k] += v
        totals["tick"] += wall
        state["ticks"] += 1

    def observe(self, _orig=XMetaWorldRobot.get_observation):
        now = time.perf_counter()
        close_tick(now)
        tick.clear()
        state["start"] = now
        return timed("get_observation", _orig)(self)

    def boundary(fn):
        def wrapper(*args, **kwargs):
            tick["boundary"] = 1.0
            return fn(*args, **kwargs)

        return wrapper

    engine_init = SyncInferenceEngine.__init__

    def init(self, *args, **kwargs):
        engine_init(self, *args, **kwargs)
        self._policy.select_action = timed("policy", self._policy.select_action)

    XMetaWorldRobot.get_observation = observe
    XMetaWorldRobot.send_action = timed("send_action", XMetaWorldRobot.send_action)
    XMetaWorldRobot._end_episode = boundary(XMetaWorldRobot._end_episode)
    MujocoObservationBuilder.build = timed("render", MujocoObservationBuilder.build)
    DepthToPointCloudStep.observation = timed("depth step", DepthToPointCloudStep.observation)
    SyncInferenceEngine.__init__ = init
    SyncInferenceEngine.get_action = timed("inference", SyncInferenceEngine.get_action)
    LeRobotDataset.add_frame = timed("add_frame", LeRobotDataset.add_frame)
    LeRobotDataset.save_episode = boundary(LeRobotDataset.save_episode)
    episodic.precise_sleep = timed("sleep", episodic.precise_sleep)

    with tempfile.TemporaryDirectory() as tmp:
        sys.argv = ["lerobot-rollout", "--robot.type=x_metaworld_robot", "--robot.task=door-open-v3",
                    "--robot.seed=1000", f"--robot.episode_length={episode_length}", *robot_args,
                    f"--robot.log_dir={tmp}/log", f"--policy.path={checkpoint}", "--strategy.type=episodic",
                    "--strategy.reset_to_initial_position=false", "--dataset.repo_id=local/rollout_bench",
                    f"--dataset.root={tmp}/data", f"--dataset.num_episodes={episodes}",
                    "--dataset.episode_time_s=600", "--dataset.reset_time_s=0", "--dataset.fps=80", "--fps=1000",
                    "--dataset.push_to_hub=false", "--dataset.single_task=open the door", "--play_sounds=false",
                    "--device=cpu"]  # fmt: skip
        lerobot_rollout.main()
        log = [json.loads(line) for line in Path(tmp, "log", "episodes.jsonl").read_text().splitlines()]
    Path(result).write_text(json.dumps({**state, "totals": dict(totals), "episodes": len(log)}))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", action="append", default=[], help="NAME=PATH (repeatable)")
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--episode_length", type=int, default=120, help="ticks per episode (the robot's step cap)")
    p.add_argument("--out", type=Path)
    p.add_argument("--_child", nargs=4, help=argparse.SUPPRESS)
    args, robot_args = p.parse_known_args()
    if args._child:
        checkpoint, episodes, length, result = args._child
        child(checkpoint, int(episodes), int(length), robot_args, result)
        return
    if not args.checkpoint:
        p.error("give at least one --checkpoint NAME=PATH")

    rows = {}
    for spec in args.checkpoint:
        name, path = spec.split("=", 1)
        cfg = json.loads((Path(path) / "config.json").read_text())
        # the robot gives what the checkpoint reads: the point-cloud policies read the depth image in
        # their preprocessor (the robot's default RGB-D camera, as recorded), ACT its RGB image
        camera = [k for k in cfg["input_features"] if k.startswith("observation.images.")]
        extra = []
        if camera:
            shape = cfg["input_features"][camera[0]]["shape"]
            extra = ["--robot.obs.depth=false", f"--robot.obs.image_height={shape[1]}",
                     f"--robot.obs.image_width={shape[2]}"]  # fmt: skip
        with tempfile.NamedTemporaryFile(suffix=".json") as f:
            subprocess.run([sys.executable, __file__, "--_child", path, str(args.episodes), str(args.episode_length),
                            f.name, *extra], check=True, env={**os.environ, "HF_HUB_OFFLINE": "1"})  # fmt: skip
            rows[name] = (json.loads(Path(f.name).read_text()), extra)

    lines = ["lerobot-rollout on x_metaworld_robot (door-open-v3, reset seeds 1000...), sync inference, episodic,",
             f"{args.episodes} episodes of {args.episode_length} ticks per checkpoint, --fps=1000 (no sleep), CPU",
             f"command: {command()}", f"machine: {machine()}", f"load average (1/5/15 min) at the end: {loadavg()}",
             f"date: {time.strftime('%Y-%m-%d')}", ""]  # fmt: skip
    names = list(rows)
    lines.append(f"{'ms per tick':<22}" + "".join(f"{n:>14}" for n in names))
    for part in [*PARTS, "tick"]:
        vals = [1000 * rows[n][0]["totals"].get(part, 0.0) / rows[n][0]["ticks"] for n in names]
        lines.append(f"{part:<22}" + "".join(f"{v:>14.2f}" for v in vals))
    lines.append(f"{'steps/s':<22}" + "".join(f"{rows[n][0]['ticks'] / rows[n][0]['totals']['tick']:>14.1f}"
                                          for n in names))  # fmt: skip
    lines.append(f"{'ticks measured':<22}" + "".join(f"{rows[n][0]['ticks']:>14d}" for n in names))
    lines.append("(ticks that end an episode are left out: the robot's reset, LeRobot's save_episode)")
    lines.append("")
    for n, spec in zip(names, args.checkpoint, strict=True):
        lines.append(f"{spec}  robot args: {' '.join(rows[n][1])}")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
