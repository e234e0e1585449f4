"""``lerobot-ximitator-record``: record scripted-expert demos (MetaWorld, Fetch, Adroit door) as a LeRobotDataset.

What is recorded and how: :mod:`lerobot_ximitator.data.recorder`. ``--help`` lists every option;
``--env=fetch`` / ``--env=adroit`` switch the env family (and the defaults)::

    lerobot-ximitator-record --task=assembly-v3 --num_episodes=10 --seed=0 \\
        --dataset.repo_id=local/mw_assembly --dataset.root=data/mw_assembly
"""

import sys

from lerobot_ximitator.cli.common import quiet_dataset_progress, run_cli
from lerobot_ximitator.data.recorder import RECORD_CONFIGS, RecordConfig, RecordSummary, record


def _record_cli(cfg: RecordConfig) -> RecordSummary:
    quiet_dataset_progress()
    summary = record(cfg)
    print(summary.format())
    return summary


def _env_from_argv(argv: list[str]) -> str:
    """The value of ``--env`` on the command line (``--env=fetch`` or ``--env fetch``); default metaworld."""
    for i, arg in enumerate(argv):
        if arg.startswith("--env="):
            return arg.split("=", 1)[1].strip()
        if arg == "--env" and i + 1 < len(argv):
            return argv[i + 1].strip()
    return "metaworld"


def main() -> None:
    """Console entry point ``lerobot-ximitator-record`` (``--help`` lists every option)."""
    from lerobot.configs import parser

    def entry() -> None:
        env = _env_from_argv(sys.argv[1:])
        if env not in RECORD_CONFIGS:
            raise ValueError(f"Unknown env {env!r}; choose one of {list(RECORD_CONFIGS)} (e.g. --env=fetch)")
        config_class = RECORD_CONFIGS[env]

        def run(cfg: config_class) -> RecordSummary:  # type: ignore[valid-type]
            return _record_cli(cfg)

        parser.wrap()(run)()

    run_cli(entry)


if __name__ == "__main__":
    main()
