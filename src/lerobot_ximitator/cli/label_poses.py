"""``lerobot-ximitator-label-poses``: write ``observation.object_pose`` into a copy of a LeRobot dataset, from
markers in its colour images or a mesh tracked in its depth images (:mod:`lerobot_ximitator.labels.label`,
docs/labels.md)::

    lerobot-ximitator-label-poses --repo_id=<user>/<rgbd_demos> --method=marker --markers=markers.json \\
        --calibration=calibration.json --output.repo_id=<user>/<demos_posed> --output.root=data/demos_posed
"""

# no `from __future__ import annotations`: draccus reads the type of _label_cli()
from lerobot_ximitator.cli.common import quiet_dataset_progress, run_cli
from lerobot_ximitator.labels.label import LabelPosesConfig, LabelSummary, label_poses


def _label_cli(cfg: LabelPosesConfig) -> LabelSummary:
    quiet_dataset_progress()
    summary = label_poses(cfg)
    print(summary.format())
    return summary


def main() -> None:
    """Console entry point ``lerobot-ximitator-label-poses``."""
    from lerobot.configs import parser

    run_cli(parser.wrap()(_label_cli))


if __name__ == "__main__":
    main()
