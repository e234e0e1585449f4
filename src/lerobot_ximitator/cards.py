"""Hugging Face Hub cards: the model card of every policy type and the dataset card of our recordings.

``lerobot-train --policy.push_to_hub=true`` calls the policy's ``push_model_to_hub`` (LeRobot's), which
saves the weights and config, asks the policy for its card (:meth:`~lerobot_ximitator.policies.model_card.ModelCardMixin.generate_model_card`,
ours) and uploads both; lerobot-train then pushes the two processors. Nothing else changes, so a
pushed checkpoint loads back with ``--policy.path=<user>/<name>`` in lerobot-eval, lerobot-train and
lerobot-ximitator-pose-eval.

Our card keeps LeRobot's card data (YAML header, feature tables, dataset and training sections, built
by LeRobot's own ``_build_card_context``) and adds what a reader of an X-Imitator checkpoint needs:
the method and its base policy, the ``observation.object_pose`` training target (objects, frame), the
key options (N, H, K, lambda, mode), the exact ``lerobot-eval`` command for the env the data came
from and, where lerobot-eval results exist, the success rate.

The dataset card (:func:`dataset_card_kwargs`) is what the recorder's ``--push_to_hub`` sends; pushing a
checkpoint after evaluation, with its results on the card, is ``lerobot-ximitator-push``
(:mod:`lerobot_ximitator.cli.push`).
"""

from __future__ import annotations

import json
from importlib.resources import files
from pathlib import Path
from typing import Any

from huggingface_hub import ModelCard, ModelCardData, constants

from lerobot_ximitator.features import OBJECT_POSE
from lerobot_ximitator.observation.config import ObservationConfig
from lerobot_ximitator.observation.settings import dataset_info

PAPER_TITLE = "X-Imitator: Spatial-Aware Imitation Learning via Bidirectional Action-Pose Interaction"
PAPER_AUTHORS = "Kai Xiong, Hongjie Fang, Lixin Yang, Cewu Lu"
CARD_TAGS = ("robotics", "lerobot", "imitation-learning")

BASE_POLICIES: dict[str, dict[str, str]] = {
    "dp3": {
        "name": "DP3 (3D Diffusion Policy)",
        "url": "https://arxiv.org/abs/2403.03954",
        "what": "a point-cloud encoder (MLP + max-pool) and a 1-d conditional UNet diffusion action head",
    },
    "rise": {
        "name": "RISE",
        "url": "https://arxiv.org/abs/2404.12281",
        "what": "a sparse 3-d convolutional point-cloud encoder, a transformer readout and a diffusion action head",
    },
    "act": {
        "name": "ACT (Action Chunking with Transformers)",
        "url": "https://arxiv.org/abs/2304.13705",
        "what": "a ResNet image encoder, a transformer encoder-decoder and a CVAE over action chunks",
    },
}
"""What each base policy is; an X- type ``x_<base>`` is X-Imitator on that base."""


def card_extra_tags(policy_type: str) -> set[str]:
    """Tags that say what a checkpoint is: ``x-imitator`` for X- types, ``point-cloud`` for their inputs."""
    tags = {"x-imitator"} if policy_type.startswith("x_") else set()
    return tags | ({"point-cloud"} if base_policy_type(policy_type) in ("dp3", "rise") else set())


def base_policy_type(policy_type: str) -> str:
    """``x_dp3`` -> ``dp3``; a base type is its own base."""
    return policy_type.removeprefix("x_")


def _flag_value(value: Any) -> str:
    """A value as draccus reads it on a command line (lists as ``[a,b]``, bools lower-case)."""
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, list | tuple):
        return "[" + ",".join(_flag_value(v) for v in value) + "]"
    return str(value)


def takes_obs_settings(env_type: str | None) -> bool:
    """Whether ``--env.type=env_type`` is one of this package's (``x_*``: ``--env.obs.*``, true poses in
    ``info``) rather than one of LeRobot's own (``metaworld``, ``aloha``: fixed features). None: ours."""
    return env_type is None or env_type.startswith("x_")


def env_obs_flags(sidecar: dict[str, Any]) -> list[str]:
    """The ``--env.obs.*`` flags that rebuild a recording's observation settings in the eval env.

    The preset the recording started from, plus every field whose recorded value differs from it
    (e.g. ``--env.obs.num_points=512``): the policy refuses an env whose settings differ.
    """
    if not takes_obs_settings(sidecar.get("env_type")):
        return []  # LeRobot's own env types have fixed features and no --env.obs
    preset = sidecar.get("obs_preset") or "default"
    flags = [f"--env.obs.preset={preset}"]
    recorded = sidecar.get("obs")
    if isinstance(recorded, dict):
        base = ObservationConfig(preset=preset).to_dict()
        for key, value in recorded.items():
            if key in base and json.dumps(base[key]) != json.dumps(value):
                flags.append(f"--env.obs.{key}={_flag_value(value)}")
    return flags


def pose_feature_summary(dataset_meta: Any, sidecar: dict[str, Any] | None) -> dict[str, Any] | None:
    """What the dataset's ``observation.object_pose`` holds: object count, frame and target names."""
    features = getattr(dataset_meta, "features", None) or {}
    feature = features.get(OBJECT_POSE)
    if feature is None:
        return None
    names = feature.get("names") or []
    frames = sorted({name.split("@", 1)[1] for name in names if "@" in name})
    n_dims = int(feature["shape"][0])
    return {
        "dims": n_dims,
        "objects": n_dims // 9,
        "frame": ", ".join(frames) if frames else "not recorded",
        "targets": (sidecar or {}).get("targets") or {},
    }


def eval_summary(eval_info: dict[str, Any]) -> list[dict[str, Any]]:
    """Per-task success rows (task, episodes, success %) from a lerobot-eval ``eval_info.json``."""
    rows = []
    for entry in eval_info.get("per_task", []):
        successes = entry.get("metrics", {}).get("successes", [])
        if successes:
            rows.append({
                "task": entry.get("task_group") or entry.get("task") or "?",
                "episodes": len(successes),
                "successes": int(sum(bool(s) for s in successes)),
                "pc_success": 100.0 * sum(bool(s) for s in successes) / len(successes),
            })  # fmt: skip
    if not rows and "overall" in eval_info:
        overall = eval_info["overall"]
        rows.append({"task": "overall", "episodes": overall.get("n_episodes"), "successes": None,
                     "pc_success": overall.get("pc_success")})  # fmt: skip
    return rows


def _options(config: Any) -> list[tuple[str, Any, str]]:
    """The key options of a config as (name, value, meaning) rows; X- rows only for X- configs."""
    rows: list[tuple[str, Any, str]] = [
        ("n_obs_steps", getattr(config, "n_obs_steps", None), "observation frames per prediction"),
        ("horizon", getattr(config, "horizon", None), "H, predicted chunk length"),
        ("n_action_steps", getattr(config, "n_action_steps", None), "K, actions executed per chunk"),
    ]
    inter = getattr(config, "interaction", None)
    if inter is not None:
        rows += [
            ("interaction.mode", inter.mode, "which past chunk conditions which branch"),
            ("interaction.n_cond_steps", inter.n_cond_steps, "N, length of the past action / pose chunk"),
            (
                "interaction.pose_loss_weight",
                inter.pose_loss_weight,
                "lambda in L = L_action + lambda L_pose",
            ),
            ("interaction.fusion", inter.fusion, "how a past chunk joins the base's features"),
        ]
    return [row for row in rows if row[1] is not None]


def build_model_card(
    config: Any,
    *,
    dataset_repo_id: str,
    license: str | None = None,
    tags: list[str] | None = None,
    cfg: Any = None,
    dataset_meta: Any = None,
    eval_info: dict[str, Any] | None = None,
) -> ModelCard:
    """The model card (README.md) of a dp3 / x_dp3 / rise / x_rise / x_act checkpoint.

    Args:
        config: the policy config (its ``type``, features, chunking and ``interaction``).
        dataset_repo_id, license, tags, cfg, dataset_meta: what LeRobot's ``push_model_to_hub`` passes.
        eval_info: a lerobot-eval ``eval_info.json`` (its success rate goes on the card), or None.
    """
    from lerobot.policies.pretrained import _build_card_context

    policy_type = config.type
    base = base_policy_type(policy_type)
    sidecar = dataset_info(getattr(dataset_meta, "features", None), getattr(dataset_meta, "root", None))
    card_data = ModelCardData(
        license=license or "apache-2.0",
        library_name="lerobot",
        pipeline_tag="robotics",
        tags=sorted(set(tags or []) | set(CARD_TAGS) | {policy_type} | card_extra_tags(policy_type)),
        model_name=policy_type,
        datasets=dataset_repo_id,
    )
    context = _build_card_context(cfg, dataset_meta, config.input_features, config.output_features)
    tasks = (sidecar or {}).get("tasks") or (context["dataset"] or {}).get("tasks") or []
    env_type = (sidecar or {}).get("env_type")
    context.update(
        policy_type=policy_type,
        is_x=policy_type.startswith("x_"),
        base=BASE_POLICIES.get(base, {"name": base, "url": "", "what": ""}),
        base_type=base,
        paper_title=PAPER_TITLE,
        paper_authors=PAPER_AUTHORS,
        pose=pose_feature_summary(dataset_meta, sidecar),
        pose_dim=getattr(config, "pose_dim", None),
        options=_options(config),
        policy_repo_id=getattr(config, "repo_id", None) or "<hf_user>/<policy_repo_id>",
        env_type=env_type,
        env_task=tasks[0] if tasks else None,
        env_flags=" ".join(env_obs_flags(sidecar)) if sidecar else "",
        pose_eval_env=takes_obs_settings(env_type),
        results=eval_summary(eval_info) if eval_info else [],
    )
    template = files("lerobot_ximitator").joinpath("templates/model_card.md").read_text(encoding="utf-8")
    card = ModelCard.from_template(card_data, template_str=template, **context)
    if not constants.is_offline_mode():  # the Hub checks the YAML header; offline there is nothing to ask
        card.validate()
    return card


def dataset_card_kwargs(dataset_root: str | Path, repo_id: str) -> dict[str, Any]:
    """What the recorder passes to ``LeRobotDataset.push_to_hub``: tags and a description of our features.

    LeRobot's dataset card shows ``meta/info.json``; the description says what ``observation.point_cloud``
    and ``observation.object_pose`` hold, which objects the poses track, and the commands that train
    on the dataset and evaluate in the env it came from.
    """
    sidecar = dataset_info(None, dataset_root)
    tasks = sidecar.get("tasks") or []
    targets = sidecar.get("targets") or {}
    target_text = "; ".join(
        f"{task}: " + ", ".join(f"`{n}`" for n in names) for task, names in targets.items()
    )
    env = sidecar.get("env_type", "x_metaworld")
    flags = " ".join(env_obs_flags(sidecar)) if sidecar else ""
    stock_env = not takes_obs_settings(env)  # LeRobot's own env layout: images and state, no cloud
    policy = "x_act" if stock_env else "x_dp3"
    source = sidecar.get("source") or {}
    origin = (
        f"converted with `lerobot-ximitator-convert-minari` from the Minari dataset `{source['minari_dataset']}` "
        f"(replayed in {env}, every frame rendered there; "
        + ("successful episodes only" if source.get("success_only") else "every episode")
        + ")"
        if source.get("minari_dataset")
        else f"recorded with `lerobot-ximitator-record` from scripted {env} experts (successful episodes only)"
    )
    description = (
        f"Expert demonstrations for X-Imitator policies, {origin}. "
        f"Tasks: {', '.join(tasks) or 'see meta/info.json'}.\n\n"
        + (
            "Besides LeRobot's usual features it holds `observation.point_cloud` ((P, 3) xyz or (P, 6) xyz + rgb, "
            "world frame, metres) and "
            if not stock_env
            else f"It has exactly the features of LeRobot's `--env.type={env}` plus "
        )
        + f"`observation.object_pose`: per target object 9 values `[tx, ty, tz, R00, "
        f"R10, R20, R01, R11, R21]` (translation, then the first two columns of the rotation matrix), world "
        f"frame; the X- policies learn it as a training target. Targets: {target_text or 'see meta/info.json'}. "
        + (
            "`meta/ximitator.json` stores the observation settings of the recording.\n\n"
            if not stock_env
            else "`meta/ximitator.json` stores each episode's reset seed.\n\n"
        )
        + f"Train: `lerobot-train --policy.type={policy} --dataset.repo_id={repo_id}`. Evaluate: `lerobot-eval "
        f"--policy.path=<checkpoint> --env.type={env} --env.task={tasks[0] if tasks else '<task>'} {flags}`."
    )
    return {
        "tags": ["x-imitator", "point-cloud", "object-pose", *tasks],
        "dataset_description": description,
        "paper": f"{PAPER_TITLE} ({PAPER_AUTHORS})",
    }
