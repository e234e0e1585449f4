"""``lerobot-ximitator-pose-eval``: roll out an X- policy and plot its predicted poses against the simulator's.

Takes the same flags as ``lerobot-eval`` plus the oracle (``--oracle=gt`` / ``gt_noise``); what it
measures and writes: :mod:`lerobot_ximitator.diagnostics`::

    lerobot-ximitator-pose-eval --policy.path=outputs/.../pretrained_model --env.type=x_metaworld \\
        --env.task=reach-v3 --eval.n_episodes=2 --eval.batch_size=2 --output_dir=outputs/pose_eval
"""

import json  # no `from __future__ import annotations`: draccus reads the type of pose_eval()
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from lerobot.configs import parser
from lerobot.configs.eval import EvalPipelineConfig
from lerobot.envs.factory import make_env, make_env_pre_post_processors
from lerobot.policies.factory import make_policy, make_pre_post_processors
from lerobot.utils.random_utils import set_seed
from lerobot.utils.utils import init_logging

from lerobot_ximitator.diagnostics import ORACLES, plot_pose_chunks, plot_pose_errors, rollout_pose_errors


@dataclass
class PoseEvalConfig(EvalPipelineConfig):
    """``lerobot-eval``'s config plus the oracle.

    Args:
        oracle: None (the policy's own predicted past poses), "gt" or "gt_noise" (see the module doc).
        oracle_rotation_noise: radians, std of each component of the rotation vector ("gt_noise").
        oracle_translation_noise: metres, std per axis ("gt_noise").
    """

    oracle: str | None = None
    oracle_rotation_noise: float = 0.2
    oracle_translation_noise: float = 0.02

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.oracle not in ORACLES:
            raise ValueError(f"--oracle must be gt or gt_noise (or unset), got {self.oracle!r}")
        if self.oracle_rotation_noise < 0 or self.oracle_translation_noise < 0:
            raise ValueError("--oracle_rotation_noise and --oracle_translation_noise must be >= 0")


@parser.wrap()
def pose_eval(
    cfg: PoseEvalConfig,
) -> dict:  # no `from __future__ import annotations`: draccus reads the type
    out_dir = Path(cfg.output_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if cfg.seed is not None:
        # as lerobot-eval does: the policy's sampling is then a function of --seed, not of whatever drew
        # random numbers in this process before
        set_seed(cfg.seed)
    envs = make_env(cfg.env, n_envs=cfg.eval.batch_size, use_async_envs=False)
    env = next(iter(next(iter(envs.values())).values()))
    policy = make_policy(cfg=cfg.policy, env_cfg=cfg.env, rename_map=cfg.rename_map)
    policy.eval()
    pre, post = make_pre_post_processors(
        policy_cfg=cfg.policy,
        pretrained_path=cfg.policy.pretrained_path,
        preprocessor_overrides={
            "device_processor": {"device": str(policy.config.device)},
            "rename_observations_processor": {"rename_map": cfg.rename_map},
        },
    )
    env_pre, env_post = make_env_pre_post_processors(env_cfg=cfg.env, policy_cfg=cfg.policy)
    episodes: list[dict] = []
    seed = cfg.seed or 0
    while len(episodes) < cfg.eval.n_episodes:
        episodes += rollout_pose_errors(
            policy, env, pre, post, env_pre, env_post, seed + len(episodes), oracle=cfg.oracle,
            oracle_noise=(cfg.oracle_rotation_noise, cfg.oracle_translation_noise),
        )  # fmt: skip
    episodes = episodes[: cfg.eval.n_episodes]
    env.close()
    summary = {
        "task": cfg.env.task,
        "oracle": cfg.oracle,
        "oracle_noise": [cfg.oracle_rotation_noise, cfg.oracle_translation_noise]
        if cfg.oracle == "gt_noise"
        else None,
        "n_episodes": len(episodes),
        "success_rate": float(np.mean([e["success"] for e in episodes])),
        "mean_translation_error_cm": float(np.mean([np.mean(e["trans_cm"]) for e in episodes])),
        "mean_rotation_error_deg": float(np.mean([np.mean(e["rot_deg"]) for e in episodes])),
    }
    with open(out_dir / "pose_errors.json", "w") as f:
        json.dump({"summary": summary, "episodes": episodes}, f)
    errors_png, traj_png = plot_pose_errors(episodes, out_dir)
    chunks_png = plot_pose_chunks(episodes[0], policy.config.n_action_steps, out_dir)
    logging.info("pose diagnostics: %s", summary)
    print(json.dumps(summary, indent=2))
    print(
        f"pose error numbers: {out_dir / 'pose_errors.json'}\nplots: {errors_png}, {traj_png}, {chunks_png}"
    )
    return summary


def main() -> None:
    init_logging()
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()
    pose_eval()


if __name__ == "__main__":
    main()
