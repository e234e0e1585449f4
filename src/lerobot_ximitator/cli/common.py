"""What every command of this package shares."""

from __future__ import annotations

import contextlib
import sys
from typing import Any


def run_cli(entry: Any) -> None:
    """Run a draccus entry point (``parser.wrap()(fn)``) with our exit codes: a clear one-line error and
    exit 1 for bad input (missing files, bad values, failed runs), 2 for unparsable arguments, 130 on
    Ctrl-C."""
    from draccus.utils import DraccusException

    try:
        entry()
    except (FileExistsError, FileNotFoundError, ValueError, RuntimeError) as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(1)
    except DraccusException as e:
        # draccus wraps our configs' ValueErrors ("Couldn't instantiate class ..."): show the reason.
        cause = e.__cause__ if isinstance(e.__cause__, ValueError) else e
        print(f"error: {cause}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        sys.exit(130)


def quiet_dataset_progress() -> None:
    """Silence the per-episode "Map: ..." progress bars of Hugging Face ``datasets``: they drown our own."""
    with contextlib.suppress(Exception):
        from datasets.utils.logging import disable_progress_bar

        disable_progress_bar()
