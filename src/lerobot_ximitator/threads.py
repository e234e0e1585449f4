"""torch's intra-op thread count, limited for a stretch of small ops.

Small tensor ops gain nothing from torch's intra-op thread pool, and on a busy 2-core machine the
pool costs more than the ops: the decoded-frame cache's build (``data/frame_cache.py``: ~2.5 ms per
128x128 frame copy through the pool against a few microseconds on one thread) and the pose branch
of the X- policies (``core/background.py``: batch-1 UNet calls, run on one thread both inline and on
the worker so that the two give bit-identical numbers).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch


@contextlib.contextmanager
def one_intra_op_thread() -> Iterator[None]:
    """Run torch ops of this thread on one intra-op thread for the duration; restore the setting after."""
    threads = torch.get_num_threads()
    if threads == 1:
        yield
        return
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)
