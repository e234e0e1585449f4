"""Run LeRobot's own ``lerobot-train`` entry point on several datasets in one process (tests only).

    python tests/train_each.py <output_root> <repo_id>=<root>[::<extra arg>...] ... -- <train args>

For each dataset it sets ``sys.argv`` to ``lerobot-train --dataset.repo_id=... --dataset.root=...
--output_dir=<output_root>/<i> <train args> <extra args>`` and calls ``lerobot.scripts.lerobot_train.main``, the
function the ``lerobot-train`` command runs: the stock code path, without paying for the imports once
per dataset. A failure stops at once with that dataset's error.
"""

from __future__ import annotations

import sys
from pathlib import Path

from lerobot.scripts.lerobot_train import main


def run(argv: list[str]) -> None:
    split = argv.index("--")
    output_root, datasets, train_args = Path(argv[0]), argv[1:split], argv[split + 1 :]
    for i, spec in enumerate(datasets):
        dataset, *extra = spec.split("::")
        repo_id, root = dataset.split("=", 1)
        sys.argv = ["lerobot-train", f"--dataset.repo_id={repo_id}", f"--dataset.root={root}",
                    f"--output_dir={output_root / str(i)}", *train_args, *extra]  # fmt: skip
        print(f"=== training on {root}", flush=True)
        main()


if __name__ == "__main__":
    run(sys.argv[1:])
