"""``lerobot-ximitator-depth-to-cloud``: an RGB-D LeRobot dataset -> the same demos with ``observation.point_cloud``.

What it makes and how a policy trained on it acts from depth: :mod:`lerobot_ximitator.data.depth_converter`
and docs/rgbd.md. ``--help`` lists every option::

    lerobot-ximitator-depth-to-cloud --repo_id=<user>/<rgbd_demos> --calibration=calibration.json \\
        --output.repo_id=<user>/<demos_cloud> --output.root=data/demos_cloud
"""

# no `from __future__ import annotations`: draccus reads the type of _convert_cli()
from lerobot_ximitator.cli.common import quiet_dataset_progress, run_cli
from lerobot_ximitator.data.depth_converter import DepthToCloudConfig, DepthToCloudSummary, convert


def _convert_cli(cfg: DepthToCloudConfig) -> DepthToCloudSummary:
    quiet_dataset_progress()
    summary = convert(cfg)
    print(summary.format())
    return summary


def main() -> None:
    """Console entry point ``lerobot-ximitator-depth-to-cloud``."""
    from lerobot.configs import parser

    run_cli(parser.wrap()(_convert_cli))


if __name__ == "__main__":
    main()
