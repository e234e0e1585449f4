"""Where in an episode x_rise's action head errs: the open-loop action error by phase of the object's motion.

The readout probe (``probe_x_rise_readout.py``) found rise and every x_rise variant fit held-out demos
alike on average, while success falls as the past poses move x_rise's readout more. An average can hide
a phase: in door-open the door is still while the arm reaches for the handle and moves once it is
hooked, so the past pose chunk is constant for the first 20-36 frames and says nothing about the arm.
A policy that reads "the door moved" from its past to decide "keep pulling" (a copycat shortcut, the
demos reward it) would err most where the past and the future disagree: at the ONSET, the frames whose
past is still and whose next executed steps move the door. This probe splits frames by phase:

- ``still``: the object neither moved over the past chunk nor moves over the next K executed steps;
- ``onset``: still over the past, moving over the next K steps;
- ``moving``: moving over both;
- ``settling``: moved over the past, still over the next K steps.

"Moving" is a change of the object's pose vector (translation in metres and the two rotation columns,
``observation.object_pose``, object 0) above ``--threshold`` between the window's first and any later
frame. For each frame with a full past (ground-truth past poses, as ``--oracle=gt`` gives in closed loop,
no condition noise) of a recording, per phase:

- ``denoise``: the action head's denoising error on the same noise and 10 timesteps for every policy
  (the readout probe's ``denoising_error``, here per frame);
- ``executed``: the RMS error of the K executed steps the action head samples (one fixed initial noise per
  frame, the same for every policy) against the demo's, in normalised action units.

Open-loop fit cannot show a closed-loop feedback. For that, on the ``moving`` frames (and ``early``: the
moving frames that start within ``--early`` frames of the episode's first motion), the past pose chunk is
slowed: ``past_alpha = past[-1] + alpha * (past - past[-1])`` (alpha = 1: the demo's past; 0: an object
that stood still at its current pose; linear in the normalised pose vector, so the rotation columns of
alpha = 0.5 are off orthonormal by about 1-2% for the door's turn over 8 frames). ``pull_<alpha>`` is the
sampled executed translation (action dims 0-2, raw units, the same initial noise for every alpha) projected
on the demo's: sum_k <a_hat_k, a_k> / sum_k |a_k|^2, averaged over frames (1: the demo's pull). If the pull
falls with alpha, an object that moves slower than in the demos makes the policy pull slower, which moves
it slower still: a positive feedback loop that can stall a closed-loop episode the demos never show. rise
and ``mode=sep_aux`` do not read the past poses, so theirs is the same for every alpha (the probe's
control).

``follows_vision``: on the same frames, which of its two inputs the action follows when they disagree.
Each frame's past pose chunk is paired with another frame's observation (the batch rolled by one row);
with d_own = |a(obs_j, past_i) - a(obs_i, past_i)| and d_other = |a(obs_j, past_i) - a(obs_j, past_j)| (RMS
over the K executed steps, normalised units, the same initial noise), ``follows_vision`` = d_own /
(d_own + d_other), averaged over frames: 1 when the action is the other observation's (it reads the scene),
0 when it is its own past's (it reads the past poses and ignores what it sees). rise and sep_aux: 1.

Usage (from the repository root; each argument a checkpoint's pretrained_model directory, whose
train_config.json names its dataset; ``--data_root`` the recording to measure on, held-out demos):

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/probes/probe_x_rise_phase.py \\
        <run>/cells/door-open-v3/{rise,x_rise}/seed1/train/checkpoints/last/pretrained_model \\
        --data_root=<run>/data/door-open-v3_seed0

One JSON line per checkpoint.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch
from lerobot.datasets.factory import make_dataset
from lerobot.policies.factory import make_policy, make_pre_post_processors
from lerobot.utils.constants import ACTION
from lerobot.utils.import_utils import register_third_party_plugins

sys.path.insert(0, str(Path(__file__).parent))
from probe_x_rise_readout import collate, condition_and_target, frames_with_a_past, load  # noqa: E402

from lerobot_ximitator.features import OBJECT_POSE  # noqa: E402
from lerobot_ximitator.pose import POSE_DIM  # noqa: E402

PHASES = ("still", "onset", "moving", "settling")


def phases(dataset, frames: list[int], n_past: int, n_exec: int, threshold: float) -> list[str]:
    """The phase of each frame: whether object 0's pose changed over [t - n_past, t] and over
    [t, t + n_exec] (the window's first frame against every later one, clipped at the episode's end)."""
    episode = torch.as_tensor(dataset.hf_dataset["episode_index"])
    pose = torch.stack([torch.as_tensor(p) for p in dataset.hf_dataset[OBJECT_POSE]])[:, :POSE_DIM]

    def moved(start: int, stop: int) -> bool:
        idx = torch.arange(start, stop + 1)
        idx = idx[episode[idx.clamp(max=len(episode) - 1)] == episode[start]]
        idx = idx[idx < len(episode)]
        return bool((pose[idx] - pose[start]).norm(dim=-1).max() > threshold)

    out = []
    for i in frames:
        past, future = moved(i - n_past, i), moved(i, i + n_exec)
        out.append({(False, False): "still", (False, True): "onset", (True, True): "moving"}.get(
            (past, future), "settling"))  # fmt: skip
    return out


@torch.no_grad()
def per_frame_errors(
    policy,
    pre,
    dataset,
    frames: list[int],
    batch_size: int = 32,
    n_levels: int = 10,
    read_past: str = "own",
) -> tuple[torch.Tensor, torch.Tensor]:
    """(F,) denoising error and (F,) executed-step RMS error per frame, the same draws for every policy
    (``read_past``: see ``condition_and_target``)."""
    head = policy.action_head
    levels = torch.linspace(0, head.scheduler.config.num_train_timesteps - 1, n_levels).round().long()
    start_step, k = policy.config.n_obs_steps - 1, policy.config.n_action_steps
    denoise, executed = [], []
    for b, start in enumerate(range(0, len(frames), batch_size)):
        batch = pre(collate([dataset[i] for i in frames[start : start + batch_size]]))
        cond, target, valid = condition_and_target(policy, batch, policy.encode(batch), read_past=read_past)
        g = torch.Generator().manual_seed(b)
        noise = torch.randn(target.shape, generator=g)
        err = sum(
            head.loss(target, cond, valid, noise=noise, timesteps=torch.full((target.shape[0],), int(t)))
            for t in levels
        )
        denoise.append(err / len(levels))
        initial = torch.randn(target.shape, generator=g)
        sampled = head.sample(cond, noise=initial)[:, start_step : start_step + k]
        want, ok = target[:, start_step : start_step + k], valid[:, start_step : start_step + k]
        sq = (sampled - want).pow(2).mean(-1) * ok  # (B, K), padded steps left out
        executed.append((sq.sum(-1) / ok.sum(-1).clamp_min(1)).sqrt())
    return torch.cat(denoise), torch.cat(executed)


def slowed(past: torch.Tensor, alpha: float) -> torch.Tensor:
    """(B, N, D) past poses -> the same chunk with its motion scaled by alpha about its latest pose."""
    latest = past[:, -1:]
    return latest + alpha * (past - latest)


@torch.no_grad()
def pull_ratios(
    policy, pre, dataset, frames: list[int], alphas: tuple[float, ...], action_min, action_max,
    batch_size: int = 32,
) -> dict[float, torch.Tensor]:  # fmt: skip
    """{alpha: (F,) pull ratio} for the frames' executed translation under a past slowed by alpha."""
    head = policy.action_head
    start_step, k = policy.config.n_obs_steps - 1, policy.config.n_action_steps
    span = (action_max - action_min)[:3]

    def raw(a: torch.Tensor) -> torch.Tensor:  # MIN_MAX normalised (B, K, A) -> raw translation (B, K, 3)
        return (a[..., :3] + 1) / 2 * span + action_min[:3]

    out = {alpha: [] for alpha in alphas}
    for b, start in enumerate(range(0, len(frames), batch_size)):
        batch = pre(collate([dataset[i] for i in frames[start : start + batch_size]]))
        readouts = policy.encode(batch)
        _, target, valid = condition_and_target(policy, batch, readouts)
        want = raw(target[:, start_step : start_step + k])
        ok = valid[:, start_step : start_step + k].unsqueeze(-1).float()
        initial = torch.randn(target.shape, generator=torch.Generator().manual_seed(1000 + b))
        for alpha in alphas:
            cond, _, _ = condition_and_target(policy, batch, readouts, past=lambda p, a=alpha: slowed(p, a))
            got = raw(head.sample(cond, noise=initial)[:, start_step : start_step + k])
            ratio = (got * want * ok).sum(dim=(1, 2)) / (want.pow(2) * ok).sum(dim=(1, 2)).clamp_min(1e-9)
            out[alpha].append(ratio)
    return {alpha: torch.cat(r) for alpha, r in out.items()}


@torch.no_grad()
def follows_vision(policy, pre, dataset, frames: list[int], batch_size: int = 32) -> torch.Tensor:
    """(F,) d_own / (d_own + d_other) per frame; frame i's other observation is frame i - 1's (cyclic)."""
    head = policy.action_head
    start_step, k = policy.config.n_obs_steps - 1, policy.config.n_action_steps
    x = getattr(policy, "interaction", None)
    others = frames[-1:] + frames[:-1]
    out = []
    for b, start in enumerate(range(0, len(frames), batch_size)):
        batch = pre(collate([dataset[i] for i in frames[start : start + batch_size]]))
        other = pre(collate([dataset[i] for i in others[start : start + batch_size]]))
        seen_batch = dict(batch)
        for key in policy.config.observation_keys:
            seen_batch[key] = other[key]
        own, seen = policy.encode(batch), policy.encode(seen_batch)
        if x is not None:
            mine, theirs = (policy.split_training_batch(c, mask_padding=True) for c in (batch, other))
            has_past, _ = x.gate(mine.has_past, training=False)
            their_has_past, _ = x.gate(theirs.has_past, training=False)
            conds = (
                x.action_condition(own, mine.past_poses, has_past),  # own observation, own past
                x.action_condition(seen, mine.past_poses, has_past),  # other observation, own past
                x.action_condition(seen, theirs.past_poses, their_has_past),  # the other frame
            )
        else:
            conds = (policy.base_condition(own), policy.base_condition(seen), policy.base_condition(seen))
        shape = (conds[0].shape[0], head.chunk_length, head.dim)
        initial = torch.randn(shape, generator=torch.Generator().manual_seed(2000 + b))
        a_own, a_mix, a_other = (head.sample(c, noise=initial)[:, start_step : start_step + k] for c in conds)
        d_own = (a_mix - a_own).pow(2).mean(dim=(1, 2)).sqrt()  # moved away from its own frame's action
        d_other = (a_mix - a_other).pow(2).mean(dim=(1, 2)).sqrt()  # short of the other frame's action
        out.append(d_own / (d_own + d_other).clamp_min(1e-9))
    return torch.cat(out)


def first_motion(dataset, threshold: float) -> dict[int, int]:
    """{episode: index of its first frame whose object pose differs from the episode's first by > threshold}."""
    episode = torch.as_tensor(dataset.hf_dataset["episode_index"])
    pose = torch.stack([torch.as_tensor(p) for p in dataset.hf_dataset[OBJECT_POSE]])[:, :POSE_DIM]
    out = {}
    for e in episode.unique().tolist():
        rows = (episode == e).nonzero().squeeze(-1)
        moved = ((pose[rows] - pose[rows[0]]).norm(dim=-1) > threshold).nonzero()
        out[e] = int(rows[moved[0, 0]]) if len(moved) else int(rows[-1]) + 1
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoints", nargs="+", type=Path)
    ap.add_argument("--data_root", type=Path, required=True, help="the recording to measure on")
    ap.add_argument("--frames", type=int, default=512, help="frames with a full past, drawn at random")
    ap.add_argument("--threshold", type=float, default=0.02, help="pose-vector change that counts as moving")
    ap.add_argument("--alphas", type=float, nargs="+", default=[1.0, 0.5, 0.0], help="past speed factors")
    ap.add_argument("--early", type=int, default=16, help="'early' moving frames: this close to the onset")
    ap.add_argument(
        "--frame_range",
        type=int,
        nargs=2,
        metavar=("FROM", "TO"),
        help="only the frames with FROM <= frame_index < TO (e.g. 8 16: the first chunk with a past; "
        "an X- policy reads frames fewer than n_past steps in with its base query, unless --read_past=all), "
        "with just the errors (no phases, pulls or follows_vision)",
    )
    ap.add_argument("--read_past", choices=["own", "all", "none"], default="own",
                    help="with --frame_range, which rows an X- policy reads with the query from its past: "
                    "own (those with a full past, as in training), all (also the first N frames of an episode, "
                    "whose padded past window is the past a door at rest has) or none (the base query)")  # fmt: skip
    args = ap.parse_args()
    register_third_party_plugins()
    for pretrained in args.checkpoints:
        cfg, _ = load(pretrained)
        meta = make_dataset(cfg).meta
        policy = make_policy(cfg.policy, ds_meta=meta)
        policy.eval()
        pre, _ = make_pre_post_processors(cfg.policy, pretrained_path=str(pretrained))
        cfg.dataset.root, cfg.dataset.repo_id = str(args.data_root), f"local/{args.data_root.name}"
        data = make_dataset(cfg)
        interaction = getattr(policy.config, "interaction", None)
        n_past = interaction.n_cond_steps if interaction is not None else 8  # rise: x_rise's frames
        if args.frame_range is not None:
            lo, hi = args.frame_range
            index = data.hf_dataset["frame_index"]
            frames = [i for i, f in enumerate(index) if lo <= int(f) < hi]
            denoise, executed = per_frame_errors(policy, pre, data, frames, read_past=args.read_past)
            print(json.dumps({"checkpoint": str(pretrained), "policy": policy.name, "data": args.data_root.name,
                              "frame_range": [lo, hi], "read_past": args.read_past, "frames": len(frames),
                              "denoise": round(denoise.mean().item(), 4),
                              "executed": round(executed.mean().item(), 4)}))  # fmt: skip
            continue
        frames = frames_with_a_past(data, args.frames, n_past, seed=2)
        phase = phases(data, frames, n_past, policy.config.n_action_steps, args.threshold)
        denoise, executed = per_frame_errors(policy, pre, data, frames)
        out = {"checkpoint": str(pretrained), "policy": policy.name, "data": args.data_root.name}
        out["mode"] = getattr(interaction, "mode", None)
        out["readout_query"] = getattr(interaction, "readout_query", None)
        out["denoise_all"], out["executed_all"] = denoise.mean().item(), executed.mean().item()
        for name in PHASES:
            rows = torch.tensor([p == name for p in phase])
            out[f"frames_{name}"] = int(rows.sum())
            if rows.any():
                out[f"denoise_{name}"] = denoise[rows].mean().item()
                out[f"executed_{name}"] = executed[rows].mean().item()
        moving = [f for f, p in zip(frames, phase, strict=True) if p == "moving"]
        onset = first_motion(data, args.threshold)
        episode = data.hf_dataset["episode_index"]
        early = torch.tensor([f - onset[int(episode[f])] < args.early for f in moving])
        stats = {k: torch.as_tensor(v, dtype=torch.float32) for k, v in meta.stats[ACTION].items()}
        pulls = pull_ratios(policy, pre, data, moving, tuple(args.alphas), stats["min"], stats["max"])
        out["frames_early"] = int(early.sum())
        vision = follows_vision(policy, pre, data, moving)
        out["follows_vision"], out["follows_vision_early"] = vision.mean().item(), vision[early].mean().item()
        for alpha, ratio in pulls.items():
            out[f"pull_{alpha:g}"] = ratio.mean().item()
            out[f"pull_early_{alpha:g}"] = ratio[early].mean().item()
        print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in out.items()}))


if __name__ == "__main__":
    main()
