"""Run a console command's entry point several times in one process (tests only).

    python tests/one_process.py <module> <args...> [--- <args...>]...

Each group of arguments becomes ``sys.argv`` for one call of ``<module>.main()``, the function the
command runs (``lerobot-train`` is ``lerobot.scripts.lerobot_train:main``, ``lerobot-edit-dataset`` is
``lerobot.scripts.lerobot_edit_dataset:main``): the stock code path, without paying for torch's and
LeRobot's imports once per call. Each call's output starts
with a line ``=== call <i>``; a failure stops at once with that call's error.
"""

from __future__ import annotations

import importlib
import sys

SEPARATOR = "---"


def calls(argv: list[str]) -> list[list[str]]:
    groups: list[list[str]] = [[]]
    for arg in argv:
        if arg == SEPARATOR:
            groups.append([])
        else:
            groups[-1].append(arg)
    return groups


def run(module: str, argv: list[str]) -> None:
    main = importlib.import_module(module).main
    for i, args in enumerate(calls(argv)):
        sys.argv = [module, *args]
        print(f"=== call {i}", flush=True)
        main()
        sys.stdout.flush()


if __name__ == "__main__":
    run(sys.argv[1], sys.argv[2:])
