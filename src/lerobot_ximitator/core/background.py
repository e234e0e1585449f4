"""The pose branch off the action's critical path (paper, section 5: the two heads "could be
accelerated via parallel execution").

The action head of a chunk needs only F_vis and the PAST poses, and the chunk's own poses are needed
only K steps later, as the next chunk's condition. So an X- policy returns its first action as soon
as the action head is done, and samples the pose chunk on a background thread while the
environment steps. :class:`PoseJob` is that computation; :class:`PendingChunk` is one chunk whose
actions are known and whose poses may still be running. The history of executed chunks
(:class:`~lerobot_ximitator.core.interaction.PoseActionInteraction`) appends a chunk only once its
poses are in, on the caller's thread, so it is never half written.

One worker thread serves every policy in the process: pose jobs never run concurrently with each
other, only with the caller (the environment, the next action). On CUDA the job is queued on the
stream the caller was using, so it is ordered after the work that produced its inputs and before
anything the caller queues after collecting it; the thread only takes the kernel launches off the
caller's path. Bit-identical results with the switch on and off follow from the job reading no
shared random state: its noise comes from its own generator, seeded on the caller's thread.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor

import torch
from torch import Tensor

from lerobot_ximitator.threads import one_intra_op_thread

_executor: ThreadPoolExecutor | None = None
_executor_lock = threading.Lock()


def _worker() -> ThreadPoolExecutor:
    global _executor
    with _executor_lock:
        if _executor is None:
            threads = torch.get_num_threads()  # the caller's intra-op threads
            _executor = ThreadPoolExecutor(
                max_workers=1, thread_name_prefix="ximitator-pose-branch", initializer=_single_threaded
            )
            _executor.submit(lambda: None).result()  # run the initializer now
            # torch.set_num_threads also sets the default that new threads start from; restore it
            # (and the caller's own setting, which it leaves as it was).
            torch.set_num_threads(threads)
        return _executor


def _single_threaded() -> None:
    # The pose job is small (batch-1 UNet calls): intra-op threads do not speed it up, and a second
    # OpenMP thread team next to the caller's oversubscribes the cores and slows the caller's own
    # parallel regions (on 2 cores: the time-to-action rows of benchmarks/bench_x_act.py with a 2-thread
    # worker timed ACT itself far slower than its chunk row did).
    # The worker's OpenMP / MKL thread counts are per thread, so this leaves the caller's alone. The
    # inline path (async_pose_branch=false) runs the job on one thread too: same numbers either way.
    torch.get_num_threads()  # first torch's lazy per-thread init, which would later undo the next line
    torch.set_num_threads(1)


def _forget_worker_in_child() -> None:
    # A forked child has no worker thread (only the forking thread survives a fork): make a new one
    # on demand instead of queueing jobs that nothing would run.
    global _executor, _executor_lock
    _executor, _executor_lock = None, threading.Lock()


os.register_at_fork(after_in_child=_forget_worker_in_child)


def pose_generator(device: torch.device) -> torch.Generator:
    """A generator for one pose job, seeded from the global torch RNG (on the caller's thread).

    Drawing the seed on the caller's thread keeps the global RNG stream the same whether the job
    then runs inline or in the background, and the job itself touches no global random state.
    """
    seed = int(torch.randint(0, 2**62, (), dtype=torch.int64))
    return torch.Generator(device=device).manual_seed(seed)


class PoseJob:
    """One pose-chunk computation: run inline (``background=False``) or on the worker thread.

    Args:
        compute: returns the poses (B, K, 9n); called without autograd.
        background: run on the worker thread and return at once.
        device: the device of the job's tensors (selects the CUDA stream to queue on).
    """

    def __init__(self, compute: Callable[[], Tensor], background: bool, device: torch.device):
        self._poses: Tensor | None = None
        self._error: Exception | None = None
        self._future: Future | None = None
        if not background:
            # One intra-op thread, as on the worker: the same reduction order, so bit-identical poses.
            with torch.no_grad(), one_intra_op_thread():
                self._poses = compute()
            return
        stream = torch.cuda.current_stream(device) if device.type == "cuda" else None
        self._future = _worker().submit(_run, compute, stream)

    def result(self) -> Tensor:
        """The poses (B, K, 9n), waiting for the worker if needed. Re-raises the job's exception (every time)."""
        if self._future is not None:
            future, self._future = self._future, None
            try:
                self._poses = future.result()
            except Exception as exc:  # kept: the history and current_pose may both ask
                self._error = exc
        if self._error is not None:
            raise self._error
        return self._poses

    def discard(self) -> None:
        """Drop the job (``reset()`` while it runs): its result and any exception are ignored.

        The worker finishes it in the background; it writes nothing shared, so nothing goes stale.
        """
        if self._future is not None:
            self._future.add_done_callback(lambda f: f.exception())  # consume, never log
        self._future = None
        self._poses = None


def _run(compute: Callable[[], Tensor], stream: torch.cuda.Stream | None) -> Tensor:
    # Grad mode and the current CUDA stream are per thread: set both here.
    with torch.no_grad():
        if stream is None:
            return compute()
        with torch.cuda.stream(stream):
            return compute()


class PendingChunk:
    """The executed steps of one chunk: actions (B, K, Da) now, poses (B, K, 9n) from a :class:`PoseJob`."""

    def __init__(self, actions: Tensor, job: PoseJob):
        self.actions = actions
        self.job = job

    def poses(self) -> Tensor:
        """(B, K, 9n), waiting for the job. A failed job raises a RuntimeError that says so."""
        try:
            return self.job.result()
        except Exception as exc:
            raise RuntimeError(
                "the pose branch of the previous chunk failed on the background thread "
                f"({type(exc).__name__}: {exc}). The policy's history of executed chunks was cleared, so "
                "the next chunk starts without a past; set --policy.interaction.async_pose_branch=false to "
                "run the pose branch inline and see the error where it happens."
            ) from exc
