"""Work spread over a Ray cluster: `--ray` (a local cluster started for the command) or
`--ray-address ADDR` (one that runs already: `auto`, `HOST:6379`, `ray://HOST:10001`).

Tasks are module-level functions of real2sim (every node needs the same real2sim installed), their
arguments go through Ray's object store, and a task whose worker dies is run again (RETRIES). A task
that writes files writes them in a temporary folder on its node and returns them (`run_in_folder`):
the driver writes them where the user asked, so nothing depends on a shared file system.
"""

from __future__ import annotations

import contextlib
import copy
import logging
import os
import shutil
import signal
import socket
import tempfile
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

from real2sim.errors import Real2SimError
from real2sim.processes import pid_alive

RETRIES = 3
"""Times a task is run again when its worker process or node dies (a Python exception is not retried)."""


class Cluster:
    """A connection to a Ray cluster; `submit` runs a function there as a task.

    Use as a context manager: a local cluster started here is shut down on exit, a cluster given by
    address is only disconnected from.
    """

    def __init__(self, address: str | None = None, num_cpus: int | None = None):
        """address: None starts a local cluster (num_cpus CPUs, default all of them)."""
        try:
            import ray
        except ImportError:
            raise Real2SimError("--ray / --ray-address need Ray (pip install 'ray>=2.40')") from None
        self.ray = ray
        self.address, self.num_cpus = address, num_cpus
        self._remote: dict[tuple, object] = {}
        self.tasks_per_node: dict[str, int] = {}
        """Node id → tasks it ran (of those whose value was taken with get)."""

    def __enter__(self) -> Cluster:
        # "local": a cluster of our own even where RAY_ADDRESS names another
        options = ({"address": self.address} if self.address else
                   {"address": "local", "num_cpus": self.num_cpus or os.cpu_count()})
        if self.address:
            _check_reachable(self.address)
        sigterm = signal.getsignal(signal.SIGTERM)  # ray.init installs its own: the command's cleanup stays
        try:
            self.ray.init(**options, include_dashboard=False, logging_level=logging.ERROR, log_to_driver=False,
                          configure_logging=True)
            from ray.util.queue import Queue

            self.events = Queue()  # progress events: tasks put into it, the driver drains it
        except (ConnectionError, RuntimeError, ValueError) as exc:
            self.ray.shutdown()
            where = f"--ray-address {self.address}" if self.address else "--ray"
            raise Real2SimError(f"{where}: cannot start or reach a Ray cluster ({exc})") from None
        finally:
            if sigterm is not None and threading.current_thread() is threading.main_thread():
                signal.signal(signal.SIGTERM, sigterm)
        return self

    def __exit__(self, *exc) -> None:
        self.ray.shutdown()

    def resources(self) -> dict[str, float]:
        """The cluster's total resources (CPU, GPU, memory, ...)."""
        return dict(self.ray.cluster_resources())

    def nodes(self) -> list[str]:
        """Node ids of the cluster's live nodes."""
        return [n["NodeID"] for n in self.ray.nodes() if n.get("Alive")]

    def summary(self) -> str:
        """One line: how many tasks ran on how many nodes (node ids shortened)."""
        counts = ", ".join(f"{node[:8]}: {n}" for node, n in sorted(self.tasks_per_node.items()))
        return (f"Ray: {sum(self.tasks_per_node.values())} tasks on {len(self.tasks_per_node)} node(s)"
                f" ({counts}) of {len(self.nodes())}")

    def put(self, value):
        """A reference to `value` in the object store: pass it to many tasks, it is sent once."""
        return self.ray.put(value)

    def submit(self, fn: Callable, *args, num_cpus: float = 1, num_gpus: float = 0):
        """Run fn(*args) as a task; returns its ObjectRef (see wait, get)."""
        key = (num_cpus, num_gpus)
        if key not in self._remote:
            self._remote[key] = self.ray.remote(num_cpus=num_cpus, num_gpus=num_gpus, max_retries=RETRIES,
                                                retry_exceptions=False)(_on_node)
        return self._remote[key].remote(fn, *args)  # type: ignore[attr-defined]

    def wait(self, refs: list, timeout: float) -> tuple[list, list]:
        """(finished, still running) of refs, after at most `timeout` seconds."""
        if not refs:
            return [], []
        return self.ray.wait(refs, num_returns=len(refs), timeout=timeout)

    def get(self, ref):
        """A finished task's value. A real2sim error in the task is raised as it was; a task that
        failed otherwise, or whose worker died beyond its retries, raises Real2SimError."""
        try:
            node, value = self.ray.get(ref)
        except self.ray.exceptions.RayTaskError as exc:
            cause = getattr(exc, "cause", None)
            if isinstance(cause, Real2SimError):
                raise cause from None
            raise Real2SimError(f"Ray task failed: {str(exc).strip().splitlines()[-1]}") from None
        except self.ray.exceptions.RayError as exc:
            raise Real2SimError(f"Ray task failed: {str(exc).strip().splitlines()[-1]}") from None
        self.tasks_per_node[node] = self.tasks_per_node.get(node, 0) + 1
        return copy.deepcopy(value)  # the object store's arrays are read-only; a build changes its own

    def cancel(self, refs: list) -> None:
        """Stop tasks still running (Ctrl-C): their workers are killed."""
        for ref in refs:
            with contextlib.suppress(Exception):
                self.ray.cancel(ref, force=True)

    def drain(self) -> Iterator:
        """The progress events tasks have put since the last call, without blocking."""
        waiting = self.events.qsize()
        if waiting:
            yield from self.events.get_nowait_batch(waiting)


CONNECT_TIMEOUT = 5.0
"""Seconds to reach a --ray-address before it is an error (Ray itself retries for minutes)."""


def _check_reachable(address: str) -> None:
    """Real2SimError unless HOST:PORT (or ray://HOST:PORT) accepts a connection; "auto" and other
    forms are left to Ray."""
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=CONNECT_TIMEOUT).close()
    except OSError as exc:
        raise Real2SimError(f"--ray-address {address}: no Ray cluster answers there "
                            f"({exc.strerror or exc}; start one with `ray start --head`)") from None


def _on_node(fn: Callable, *args) -> tuple[str, object]:
    """The task Ray runs: (the id of the node it ran on, fn(*args))."""
    import ray

    args = copy.deepcopy(args)  # the object store's arrays are read-only; a task changes its own
    return ray.get_runtime_context().get_node_id(), fn(*args)


def run_in_folder(fn: Callable, *args) -> tuple[object, dict[str, bytes]]:
    """(fn(folder, *args), the files fn wrote in folder by relative path): for tasks whose output
    files the driver writes."""
    _remove_stale_task_folders()
    with tempfile.TemporaryDirectory(prefix=f"{TASK_FOLDER}{os.getpid()}-") as tmp:
        folder = Path(tmp)
        value = fn(folder, *args)
        files = {p.relative_to(folder).as_posix(): p.read_bytes()
                 for p in sorted(folder.rglob("*")) if p.is_file()}
    return value, files


TASK_FOLDER = "real2sim-task-"


def _remove_stale_task_folders() -> None:
    """Task folders of workers that were killed (Ctrl-C of a build cancels its tasks by force)."""
    for folder in Path(tempfile.gettempdir()).glob(f"{TASK_FOLDER}*-*"):
        pid = folder.name[len(TASK_FOLDER):].split("-")[0]
        if pid.isdigit() and not pid_alive(int(pid)):
            shutil.rmtree(folder, ignore_errors=True)


def write_files(folder: Path, files: dict[str, bytes]) -> None:
    """Write files returned by run_in_folder under folder."""
    for name, data in files.items():
        path = folder / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
