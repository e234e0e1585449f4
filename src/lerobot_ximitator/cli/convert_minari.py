"""``lerobot-ximitator-convert-minari``: a Minari Adroit dataset (D4RL demos) -> a LeRobotDataset with point clouds.

How episodes are replayed and checked: :mod:`lerobot_ximitator.data.minari_converter`. ``--help`` lists
every option::

    lerobot-ximitator-convert-minari --dataset_id=D4RL/door/expert-v2 --num_episodes=25 \\
        --dataset.repo_id=local/adroit_door --dataset.root=data/adroit_door --dataset.image_mode=none
"""

# no `from __future__ import annotations`: draccus reads the type of _convert_cli()
from lerobot_ximitator.cli.common import quiet_dataset_progress, run_cli
from lerobot_ximitator.data.minari_converter import ConvertConfig, ConvertSummary, convert


def _convert_cli(cfg: ConvertConfig) -> ConvertSummary:
    quiet_dataset_progress()
    summary = convert(cfg)
    print(summary.format())
    return summary


def main() -> None:
    """Console entry point ``lerobot-ximitator-convert-minari`` (``--help`` lists every option)."""
    from lerobot.configs import parser

    run_cli(parser.wrap()(_convert_cli))


if __name__ == "__main__":
    main()
