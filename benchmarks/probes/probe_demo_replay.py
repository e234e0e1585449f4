"""The demos replayed through the policy's inference path: is chunk 1 off on the demos' own states too?

In closed loop x_rise's second chunk (steps 8-15, the first whose readout query comes from the past)
leaves the scripted expert's action in 40 of 50 episodes (``door_chunks.py``), while on the demos' frames
8-15 the phase probe, which builds the condition the way training does (``split_training_batch``), finds
it as close to the demos as rise. Two things differ between those measurements: the states (the demos'
or the policy's own) and the code path (training's window or ``select_action`` with its history). This
probe holds the states fixed at the demos' and runs the inference path: per episode, ``policy.reset()``,
then every frame's recorded observation through the policy's preprocessor and ``select_action`` (as
``lerobot-eval`` calls it; the history fills with the policy's own executed actions and predicted poses),
and the returned action compared with the demo's (the scripted expert's action in that very state):
RMS over the translation dims 0-2 in the env's [-1, 1] units, averaged over the steps of each executed
chunk, as ``door_chunks.py`` gives it for closed loop. ``--oracle`` puts the demo's true past poses in the history's place
(``past_pose_override``, as ``lerobot-ximitator-pose-eval --oracle=gt`` does).

At every chunk with a past it also checks the code paths against each other: the action head's
condition ``select_action`` builds (captured from ``action_head.sample``) against the one
``condition_and_target`` builds from the training window of the same frame with the same past poses
(the oracle's, so both read the demo's poses): ``max_cond_gap`` is their largest absolute difference.

Each episode's sampling is seeded with its index, so the same episodes get the same draws in every
checkpoint. Prints one JSON line per checkpoint; ``--summarise <its output>`` then gives each checkpoint's
paired difference from the first, per chunk.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/probes/probe_demo_replay.py \\
        --root=<run>/data/door-open-v3_seed0 <run>/cells/door-open-v3/x_rise/seed1/train/checkpoints/last/pretrained_model ...
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch
from lerobot.datasets.factory import make_dataset
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.policies.factory import make_policy, make_pre_post_processors
from lerobot.utils.constants import ACTION
from lerobot.utils.import_utils import register_third_party_plugins

from lerobot_ximitator.features import OBJECT_POSE
from lerobot_ximitator.processing import normalize_pose
from lerobot_ximitator.stats import paired_bootstrap

sys.path.insert(0, str(Path(__file__).parent))
from probe_x_rise_readout import collate, condition_and_target, load  # noqa: E402


def episode_frames(dataset: LeRobotDataset, episode: int) -> range:
    ep = dataset.meta.episodes[episode]
    return range(int(ep["dataset_from_index"]), int(ep["dataset_to_index"]))


@torch.no_grad()
def replay(pretrained: Path, root: Path, n_episodes: int, n_chunks: int, oracle: bool) -> dict:
    cfg, own = load(pretrained)
    policy = make_policy(cfg.policy, ds_meta=own.meta)
    policy.eval()
    pre, post = make_pre_post_processors(cfg.policy, pretrained_path=str(pretrained))
    cfg.dataset.root = str(root)
    windowed = make_dataset(cfg)  # the training windows of the replayed recording's frames
    plain = LeRobotDataset(cfg.dataset.repo_id, root=root)  # its single frames, as an env gives them
    x = getattr(policy, "interaction", None)
    n_cond = x.config.n_cond_steps if x is not None else 0
    k = cfg.policy.n_action_steps

    captured: list[torch.Tensor] = []
    sample = policy.action_head.sample

    def capture(cond, *args, **kwargs):
        captured.append(cond.clone())
        return sample(cond, *args, **kwargs)

    policy.action_head.sample = capture
    keys = list(cfg.policy.input_features)
    per_chunk: list[list[float]] = [[] for _ in range(n_chunks)]
    gaps: list[float] = []
    for episode in range(min(n_episodes, plain.meta.total_episodes)):
        policy.reset()
        torch.manual_seed(episode)
        frames = list(episode_frames(plain, episode))[: n_chunks * k]
        if len(frames) < n_chunks * k:
            raise SystemExit(f"episode {episode} has {len(frames)} frames, fewer than --chunks x {k}")
        off = [0.0] * n_chunks
        for step, index in enumerate(frames):
            item = plain[index]
            obs = pre({key: item[key].unsqueeze(0) for key in keys})
            if x is not None and oracle and step >= n_cond:
                past = torch.stack([plain[i][OBJECT_POSE] for i in frames[step - n_cond : step]]).unsqueeze(0)
                x.past_pose_override = normalize_pose(pre, past)
            captured.clear()
            action = post(policy.select_action(obs))[0]
            if x is not None and oracle and captured and step >= n_cond:
                # a new chunk with the demo's past: the training path's condition for this frame
                batch = pre(collate([windowed[index]]))
                train_cond, _, _ = condition_and_target(policy, batch, policy.encode(batch))
                gaps.append((captured[0] - train_cond).abs().max().item())
            gap = action[:3].clamp(-1, 1) - item[ACTION][:3].clamp(-1, 1)
            off[step // k] += gap.pow(2).mean().sqrt().item()
        for c in range(n_chunks):
            per_chunk[c].append(off[c] / k)
        if x is not None:
            x.past_pose_override = None
    out = {
        "checkpoint": str(pretrained),
        "policy": policy.name,
        "root": str(root),
        "episodes": len(per_chunk[0]),
        "oracle": oracle,
    }
    for c, values in enumerate(per_chunk):
        out[f"chunk{c}_off_demo"] = round(sum(values) / len(values), 4)
    out["per_episode"] = [[round(v, 4) for v in vs] for vs in per_chunk]
    if gaps:
        out["max_cond_gap"] = max(gaps)
    return out


def summarise(path: Path) -> None:
    """Per chunk, each checkpoint's paired difference from the first (of the same ``oracle`` setting) in
    ``path`` (this probe's output), over the episodes: mean and 95% interval (``paired_bootstrap``)."""
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.startswith("{")]
    for oracle in sorted({r["oracle"] for r in rows}):
        ref, *others = [r for r in rows if r["oracle"] == oracle]
        for r in others:
            for c, (mine, theirs) in enumerate(zip(r["per_episode"], ref["per_episode"], strict=True)):
                d = paired_bootstrap(np.asarray([mine]), np.asarray([theirs])).interval
                further = sum(m > t for m, t in zip(mine, theirs, strict=True))
                print(json.dumps({"oracle": oracle, "chunk": c, "a": r["checkpoint"], "b": ref["checkpoint"],
                                  "a_minus_b": round(d.mean, 3), "interval": [round(d.low, 3), round(d.high, 3)],
                                  "a_further_in": f"{further} of {len(mine)}"}))  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("checkpoints", nargs="*", type=Path)
    parser.add_argument("--root", type=Path, help="the recording whose demos are replayed")
    parser.add_argument("--summarise", type=Path, help="instead: paired differences from this probe's output")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--chunks", type=int, default=4)
    parser.add_argument("--oracle", action="store_true", help="the demo's true past poses as the past")
    args = parser.parse_args()
    if args.summarise is not None:
        summarise(args.summarise)
        return
    if args.root is None or not args.checkpoints:
        parser.error("give --root and the checkpoints (or --summarise)")
    register_third_party_plugins()
    for pretrained in args.checkpoints:
        print(json.dumps(replay(pretrained, args.root, args.episodes, args.chunks, args.oracle)), flush=True)


if __name__ == "__main__":
    main()
