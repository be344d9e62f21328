"""Child processes that never outlive the build that started them (Linux parent-death signal)."""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing
import os
import signal
from concurrent import futures

PR_SET_PDEATHSIG = 1


def die_with_parent(parent_pid: int) -> None:
    """Have the kernel SIGKILL this process when its parent dies (SIGKILL of the build included).

    Args:
        parent_pid: the pid the parent had when it started this process; if the parent is already
            gone (it died before this call), exit at once.
    """
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):  # not glibc Linux: the parent's cleanup still ends its children
        pass
    if os.getppid() != parent_pid:
        os._exit(1)


def pid_alive(pid: int) -> bool:
    """Whether a process of this pid runs (another user's counts as running)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def init_pool_worker(parent_pid: int) -> None:
    """Initializer of build pool workers: die with the build; Ctrl-C is the build's to handle (it
    ends its workers itself), so a worker does not turn it into a half-finished object."""
    die_with_parent(parent_pid)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # not the CLI's handler: pool.terminate() must end a worker


@contextlib.contextmanager
def worker_pool(max_workers: int, initializer=init_pool_worker, initargs: tuple = ()):
    """A forked ProcessPoolExecutor whose workers die with this process: `initializer` (called with
    this process's pid, then initargs) must call init_pool_worker. On any error or interrupt inside
    the block the workers are killed at once; otherwise the pool is shut down normally."""
    pool = futures.ProcessPoolExecutor(max_workers=max_workers, mp_context=multiprocessing.get_context("fork"),
                                       initializer=initializer, initargs=(os.getpid(), *initargs))
    try:
        yield pool
    except BaseException:
        kill_pool(pool)
        raise
    pool.shutdown()


def kill_pool(pool) -> None:
    """End a concurrent.futures.ProcessPoolExecutor now: its workers are killed, pending work dropped."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    for proc in processes:
        with contextlib.suppress(OSError, ValueError):
            proc.kill()
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in processes:
        proc.join(timeout=5)
