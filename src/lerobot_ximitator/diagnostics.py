"""Pose diagnostics: the paper's per-step pose-error curves, from a rollout in the simulator (the library of
``lerobot-ximitator-pose-eval``, :mod:`lerobot_ximitator.cli.pose_eval`).

At every env step an X- policy has predicted the target objects' pose for the current frame
(``policy.current_pose``, from its own pose branch; no estimator runs). This compares it with the
simulator's ground truth (``info["object_pose"]`` of the ``x_metaworld`` env, never shown to the
policy) in centimetres and degrees, and saves:

* ``pose_errors.json``: per episode its reset seed, its number of steps, per step translation error
  (cm) and rotation error (deg) for every object, the predicted and true poses, and whether the
  episode succeeded. Episode k is reset with seed ``--seed + k`` (as lerobot-eval seeds its episodes);
* ``pose_errors.png``: the error curves over each episode;
* ``pose_trajectories.png``: predicted vs true object positions (x, y, z) over the first episode;
* ``pose_chunks.png``: the same, each executed chunk of predicted poses its own segment (K steps).

Takes the same flags as ``lerobot-eval``::

    lerobot-ximitator-pose-eval --policy.path=outputs/.../pretrained_model --env.type=x_metaworld \
        --env.task=reach-v3 --eval.n_episodes=2 --eval.batch_size=2 --output_dir=outputs/pose_eval

plus the paper's oracle (appendix B): ``--oracle=gt`` replaces the past-pose condition of every
chunk with the simulator's true poses of the last N frames (the past actions stay the policy's
own); ``--oracle=gt_noise`` adds zero-mean noise to them first (``--oracle_rotation_noise`` 0.2 rad,
as a world-frame rotation vector applied to R; ``--oracle_translation_noise`` 0.02 m; each frame's
noise is drawn once, seeded by ``--seed``). The success rate is reported next to the pose errors, so
"predicted vs gt vs gt + noise" is three runs on one checkpoint with the same seeds.
"""

from collections import deque
from pathlib import Path

import numpy as np
import torch
from lerobot.envs.utils import NEW_ROLLOUT_OPTION, preprocess_observation

from lerobot_ximitator.pose import perturb_pose9d, rotation_error, translation_error
from lerobot_ximitator.processing import normalize_pose, unnormalize_pose

GT_POSE_KEY = "object_pose"
ORACLES = (None, "gt", "gt_noise")


class OraclePastPoses:
    """The true (optionally noisy) object poses of each row's last N frames, as the policy's past poses.

    ``before_step(policy)`` sets ``policy.interaction.past_pose_override`` to the last N frames seen so
    far (frames t-N .. t-1 when called at frame t, before ``select_action``); ``after_step(true_pose)``
    records frame t. The history's own count still decides ``has_past`` (N executed steps).
    """

    def __init__(self, preprocessor, n_cond_steps: int, noise: tuple[float, float] | None, seed: int):
        self.preprocessor, self.noise = preprocessor, noise
        self.frames: deque[torch.Tensor] = deque(maxlen=n_cond_steps)
        self.generator = torch.Generator().manual_seed(seed)

    def before_step(self, policy) -> None:
        inter = policy.interaction
        if len(self.frames) < self.frames.maxlen:
            inter.past_pose_override = None  # no past yet: the condition is F_vis alone anyway
            return
        window = torch.stack(list(self.frames), dim=1)  # (B, N, 9n), metres
        inter.past_pose_override = normalize_pose(self.preprocessor, window)

    def after_step(self, true_pose: np.ndarray) -> None:
        pose = torch.from_numpy(true_pose).double()
        if self.noise is not None:
            pose = perturb_pose9d(pose, *self.noise, generator=self.generator)
        self.frames.append(pose.float())


def _info_pose(info: dict, num_envs: int) -> np.ndarray:
    if GT_POSE_KEY not in info:
        raise KeyError(
            f"the env's info has no '{GT_POSE_KEY}': pose diagnostics need the ground truth, which the "
            "envs of this package provide (--env.type=x_metaworld, x_adroit or x_fetch)"
        )
    return np.asarray(info[GT_POSE_KEY], dtype=np.float32).reshape(num_envs, -1)


def rollout_pose_errors(
    policy, env, preprocessor, postprocessor, env_preprocessor, env_postprocessor, seed: int,
    oracle: str | None = None, oracle_noise: tuple[float, float] = (0.2, 0.02),
) -> list[dict]:  # fmt: skip
    """Run one batch of episodes; return per-row records of predicted and true poses and errors.

    ``oracle`` "gt" / "gt_noise" conditions every chunk on the true (noisy: ``oracle_noise`` =
    (rotation rad, translation m)) poses of the last N frames instead of the policy's own.
    """
    if not hasattr(policy, "interaction"):
        raise ValueError(
            f"policy type '{policy.name}' has no pose branch: pose diagnostics need an X- policy"
        )
    n = env.num_envs
    seeds = [seed + i for i in range(n)]
    # LeRobot's FreezeAfterEpisodeEnd wrapper (lerobot-eval's envs, ours) keeps a finished row frozen
    # until a reset carries NEW_ROLLOUT_OPTION: without it a second batch would replay the first
    # batch's final states.
    observation, info = env.reset(seed=seeds, options={NEW_ROLLOUT_OPTION: True})
    policy.reset()
    done = np.zeros(n, dtype=bool)
    success = np.zeros(n, dtype=bool)
    rows: list[dict] = [{"pred": [], "true": [], "trans_cm": [], "rot_deg": []} for _ in range(n)]
    max_steps = env.call("_max_episode_steps")[0]
    truth = None
    if oracle is not None:
        noise = oracle_noise if oracle == "gt_noise" else None
        truth = OraclePastPoses(preprocessor, policy.config.interaction.n_cond_steps, noise, seed)
    for _ in range(max_steps):
        true_pose = _info_pose(info, n)
        obs = preprocess_observation(observation)
        obs["task"] = list(env.call("task"))
        obs = preprocessor(env_preprocessor(obs))
        if truth is not None:
            truth.before_step(policy)
        with torch.inference_mode():
            action = policy.select_action(obs)
        if truth is not None:
            truth.after_step(true_pose)
        action = env_postprocessor({"action": postprocessor(action)})["action"]
        pred = unnormalize_pose(preprocessor, policy.current_pose.float().cpu()).numpy()
        t_err = translation_error(torch.from_numpy(pred), torch.from_numpy(true_pose)).numpy() * 100
        r_err = np.degrees(
            rotation_error(torch.from_numpy(pred).double(), torch.from_numpy(true_pose).double()).numpy()
        )
        for i in np.flatnonzero(~done):
            rows[i]["pred"].append(pred[i].tolist())
            rows[i]["true"].append(true_pose[i].tolist())
            rows[i]["trans_cm"].append(t_err[i].tolist())
            rows[i]["rot_deg"].append(r_err[i].tolist())
        observation, _, terminated, truncated, info = env.step(action.cpu().numpy())
        step_success = np.asarray(info.get("is_success", np.zeros(n)), dtype=bool).reshape(n)
        success |= step_success & ~done
        done |= np.asarray(terminated, dtype=bool) | np.asarray(truncated, dtype=bool)
        if done.all():
            break
    policy.interaction.past_pose_override = None
    for i, row in enumerate(rows):
        row["success"] = bool(success[i])
        row["seed"] = seeds[i]
        row["steps"] = len(row["trans_cm"])
    return rows


def plot_pose_errors(episodes: list[dict], out_dir: Path) -> tuple[Path, Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
    for k, ep in enumerate(episodes):
        t = np.asarray(ep["trans_cm"])
        r = np.asarray(ep["rot_deg"])
        for obj in range(t.shape[1]):
            label = f"ep{k} obj{obj}" + (" (success)" if ep["success"] else "")
            axes[0].plot(t[:, obj], label=label)
            axes[1].plot(r[:, obj], label=label)
    axes[0].set(title="translation error", xlabel="env step", ylabel="cm")
    axes[1].set(title="rotation error (geodesic)", xlabel="env step", ylabel="degrees")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    errors_png = out_dir / "pose_errors.png"
    fig.savefig(errors_png, dpi=120)
    plt.close(fig)

    ep = episodes[0]
    pred, true = np.asarray(ep["pred"]), np.asarray(ep["true"])
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.5))
    for axis, name in enumerate("xyz"):
        for obj in range(pred.shape[1] // 9):
            axes[axis].plot(true[:, 9 * obj + axis], "k-", label=f"true obj{obj}")
            axes[axis].plot(pred[:, 9 * obj + axis], "--", label=f"predicted obj{obj}")
        axes[axis].set(title=f"object {name} (episode 0)", xlabel="env step", ylabel="m")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    traj_png = out_dir / "pose_trajectories.png"
    fig.savefig(traj_png, dpi=120)
    plt.close(fig)
    return errors_png, traj_png


def plot_pose_chunks(episode: dict, chunk_steps: int, out_dir: Path) -> Path:
    """The predicted pose chunks of one episode against the true poses: ``pose_chunks.png``.

    Each executed chunk (``chunk_steps`` = K env steps, predicted at once) is its own coloured segment,
    starting with a dot, over the true trajectory (black); the last panel is the rotation error with
    the chunk boundaries. A jump at a boundary is the next chunk disagreeing with the previous one.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pred, true = np.asarray(episode["pred"]), np.asarray(episode["true"])
    rot = np.asarray(episode["rot_deg"])
    steps = np.arange(len(pred))
    starts = range(0, len(pred), chunk_steps)
    colors = plt.get_cmap("tab10")
    fig, axes = plt.subplots(1, 4, figsize=(15, 3.5))
    for obj in range(pred.shape[1] // 9):
        for axis, name in enumerate("xyz"):
            ax = axes[axis]
            ax.plot(steps, true[:, 9 * obj + axis], "k-", linewidth=1, label="true" if obj == 0 else None)
            for c, start in enumerate(starts):
                seg = slice(start, start + chunk_steps)
                ax.plot(steps[seg], pred[seg, 9 * obj + axis], "-", color=colors(c % 10), linewidth=2)
                ax.plot(steps[start], pred[start, 9 * obj + axis], "o", color=colors(c % 10), markersize=3)
            ax.set(
                title=f"object {name}: predicted chunks (K = {chunk_steps})", xlabel="env step", ylabel="m"
            )
        axes[3].plot(steps, rot[:, obj], label=f"obj{obj}")
    for start in starts:
        axes[3].axvline(start, color="0.85", linewidth=0.8, zorder=0)
    axes[3].set(title="rotation error, chunk boundaries", xlabel="env step", ylabel="degrees")
    axes[0].legend(fontsize=7)
    fig.suptitle(
        f"seed {episode['seed']}, " + ("success" if episode["success"] else "no success"), fontsize=9
    )
    fig.tight_layout()
    path = out_dir / "pose_chunks.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
