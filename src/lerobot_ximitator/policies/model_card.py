"""Our model card in LeRobot's ``push_model_to_hub``: mixed into every policy type of this package."""

from __future__ import annotations

from typing import Any

from huggingface_hub import ModelCard

from lerobot_ximitator.cards import build_model_card


class ModelCardMixin:
    """Gives a policy our model card in LeRobot's ``push_model_to_hub`` (mix in before the LeRobot base).

    ``card_eval_info`` (a lerobot-eval ``eval_info.json`` dict, set by lerobot-ximitator-push) puts the
    measured success rate on the card; None (lerobot-train's push) says no results were attached.
    """

    card_eval_info: dict[str, Any] | None = None

    def generate_model_card(
        self,
        dataset_repo_id: str,
        model_type: str,
        license: str | None,
        tags: list[str] | None,
        cfg: Any = None,
        dataset_meta: Any = None,
    ) -> ModelCard:
        return build_model_card(
            self.config,
            dataset_repo_id=dataset_repo_id,
            license=license,
            tags=tags,
            cfg=cfg,
            dataset_meta=dataset_meta,
            eval_info=self.card_eval_info,
        )
