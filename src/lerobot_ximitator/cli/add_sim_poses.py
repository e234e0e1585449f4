"""``lerobot-ximitator-add-sim-poses``: add the simulator's object poses to a ``lerobot-record`` recording
made with ``--robot.type=x_metaworld_robot`` (:mod:`lerobot_ximitator.data.sim_poses`)::

    lerobot-ximitator-add-sim-poses --repo_id=local/door_rec --root=data/door_rec \\
        --log_dir=<the robot's --robot.log_dir> --output.repo_id=local/door_poses --output.root=data/door_poses
"""

# no `from __future__ import annotations`: draccus reads the type of _add_cli()
from pathlib import Path

from lerobot_ximitator.cli.common import quiet_dataset_progress, run_cli
from lerobot_ximitator.data.sim_poses import AddSimPosesConfig, add_sim_poses


def _add_cli(cfg: AddSimPosesConfig) -> Path:
    quiet_dataset_progress()
    root = add_sim_poses(cfg)
    print(f"wrote {root} (observation.object_pose from {cfg.log_dir})")
    return root


def main() -> None:
    """Console entry point ``lerobot-ximitator-add-sim-poses``."""
    from lerobot.configs import parser

    run_cli(parser.wrap()(_add_cli))


if __name__ == "__main__":
    main()
