"""Drive a trained X- policy in your own control loop and read its pose predictions.

``select_action`` keeps the previous action and pose chunks inside the policy, so the loop is the
usual LeRobot one: observations in, one action out. After each call, ``policy.current_pose`` holds the
policy's own estimate of the target objects' poses at this frame (normalised; the preprocessor's
statistics turn it back into metres), with no pose estimator involved. ``info["object_pose"]`` is the
simulator's ground truth, shown only to compare.

    python examples/03_custom_loop.py --checkpoint=outputs/example_01/train/checkpoints/last/pretrained_model
"""

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from lerobot.envs.factory import make_env, make_env_pre_post_processors
from lerobot.envs.utils import preprocess_observation
from lerobot.policies.factory import get_policy_class, make_pre_post_processors

from lerobot_ximitator.envs.x_metaworld_config import XMetaWorldEnvConfig
from lerobot_ximitator.observation.config import ObservationConfig
from lerobot_ximitator.pose import rotation_error, translation_error
from lerobot_ximitator.processing import unnormalize_pose


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", type=Path, required=True, help="a pretrained_model folder")
    ap.add_argument("--task", default="door-open-v3")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--seed", type=int, default=1000)
    args = ap.parse_args()

    policy_cls = get_policy_class(json.loads((args.checkpoint / "config.json").read_text())["type"])
    policy = policy_cls.from_pretrained(args.checkpoint).eval()
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(args.checkpoint))

    # The env must make observations the way the training data was made (the checkpoint remembers how).
    obs_cfg = ObservationConfig.from_dict(policy.config.observation_settings or {})
    env_cfg = XMetaWorldEnvConfig(task=args.task, obs=obs_cfg, episode_length=args.steps)
    envs = make_env(env_cfg, n_envs=1, use_async_envs=False)  # {suite: {task_id: vector env}}
    env = next(iter(next(iter(envs.values())).values()))
    env_pre, env_post = make_env_pre_post_processors(env_cfg=env_cfg, policy_cfg=policy.config)

    observation, info = env.reset(seed=[args.seed])
    policy.reset()  # a new episode: forget the previous chunks
    for step in range(args.steps):
        true_pose = np.asarray(info["object_pose"], dtype=np.float32).reshape(1, -1)
        obs = preprocess_observation(observation)
        obs["task"] = list(env.call("task"))
        with torch.inference_mode():
            action = policy.select_action(pre(env_pre(obs)))
        action = env_post({"action": post(action)})["action"]
        pose = unnormalize_pose(pre, policy.current_pose.float().cpu())  # (1, 9n), metres
        cm = translation_error(pose, torch.from_numpy(true_pose)).mean().item() * 100
        deg = np.degrees(rotation_error(pose.double(), torch.from_numpy(true_pose).double()).mean().item())
        observation, reward, terminated, truncated, info = env.step(action.cpu().numpy())
        if step % 10 == 0 or terminated[0] or truncated[0]:
            print(
                f"step {step:3d}  predicted pose {np.round(pose[0, :3].numpy(), 3)} m  error {cm:.2f} cm / {deg:.1f} deg"
            )
        if terminated[0] or truncated[0]:
            print(f"episode ended at step {step}: success = {bool(info.get('is_success', [False])[0])}")
            break
    env.close()


if __name__ == "__main__":
    main()
