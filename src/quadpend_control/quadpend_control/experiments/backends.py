"""Where the runs execute: a local process pool (default) or Ray tasks (local instance or a cluster).

Both take the same :class:`~.spec.RunTask` objects and the same worker function
(:func:`~.worker.run_task`) and yield ``(run_id, outcome)`` as runs finish, in completion order.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import socket
from collections.abc import Iterable, Iterator
from urllib.parse import urlsplit

from quadpend_control.experiments.worker import RunOutcome, run_task
from quadpend_sim.errors import ConfigError

BACKENDS = ("local", "ray")


def _shield_worker_from_sigint() -> None:
    # Ctrl-C reaches the whole process group: the parent stops the pool and keeps finished runs. Blocked as well
    # as ignored: OSQP installs its own SIGINT handler while it solves, so an ignored Ctrl-C that landed in a
    # solve still interrupted it and the run flew on with a fallback plan; a blocked one is never delivered
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})


class LocalPool:
    """One worker process per core (``workers``), no server; ``close()`` terminates unfinished runs."""

    def __init__(self, workers: int | None = None) -> None:
        #: runs that fly at once (a tuning batch)
        self.workers = workers or os.cpu_count() or 1
        self._pool = multiprocessing.get_context("fork").Pool(self.workers, initializer=_shield_worker_from_sigint)

    def run(self, tasks: Iterable) -> Iterator[tuple[str, RunOutcome]]:
        yield from self._pool.imap_unordered(run_task, tasks, chunksize=1)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.terminate()
            self._pool.join()
            self._pool = None


def check_ray_address(address: str, timeout_s: float = 3.0) -> None:
    """ConfigError (one line) unless a TCP connection to the Ray address's host:port opens."""
    if address == "auto":
        return  # Ray's own discovery of a cluster started on this machine with `ray start`
    try:
        parts = urlsplit(address if "://" in address else f"ray://{address}")
        host, port = parts.hostname, parts.port
    except ValueError:  # a malformed host ("ray://[::1") or port
        host, port = None, None
    if not host or not port:
        raise ConfigError(f"--address {address!r}: expected HOST:PORT, ray://HOST:PORT or auto")
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            pass
    except OSError as error:
        raise ConfigError(f"--address {address!r}: Ray does not answer at {host}:{port} "
                          f"({error.strerror or error})") from None


class RayBackend:
    """The runs as Ray tasks.

    Without ``address`` a local Ray instance starts with ``num_cpus=workers``, no dashboard, every
    listener on 127.0.0.1, and is shut down by ``close()``. With ``address`` (``HOST:PORT``,
    ``ray://HOST:PORT`` or ``auto``) the driver joins that cluster with Ray's own authentication.
    """

    def __init__(self, workers: int | None = None, address: str | None = None) -> None:
        if address is not None:
            check_ray_address(address)
        else:
            # Ray binds its listeners to the node IP, on Linux the routable address, unless it is told this
            # is a single-machine instance: then it uses the loopback address (read when ray is imported).
            os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
        import ray

        self._ray = ray
        if address is None:
            self.context = ray.init(num_cpus=workers or os.cpu_count() or 1, include_dashboard=False,
                                    log_to_driver=False, configure_logging=False)
        else:
            try:
                self.context = ray.init(address=address, log_to_driver=False, configure_logging=False)
            except ConnectionError as error:  # `auto` with no cluster on this machine, a node that went away
                raise ConfigError(f"--address {address!r}: {str(error).splitlines()[0]}") from None
        self._remote = ray.remote(num_cpus=1, max_retries=0)(run_task)
        self._pending: list = []
        #: runs that fly at once (a tuning batch): ``workers``, else one per CPU of the instance or cluster
        self.workers = workers or max(1, int(ray.cluster_resources().get("CPU", 1)))

    def run(self, tasks: Iterable) -> Iterator[tuple[str, RunOutcome]]:
        self._pending = [self._remote.remote(task) for task in tasks]
        while self._pending:
            done, self._pending = self._ray.wait(self._pending, num_returns=1)
            yield self._ray.get(done[0])

    def close(self) -> None:
        if self._ray is None:
            return
        for ref in self._pending:
            self._ray.cancel(ref, force=True)
        self._pending = []
        self._ray.shutdown()
        self._ray = None


def check_backend(name: str, workers: int | None = None, address: str | None = None) -> None:
    """ConfigError (one line) for backend options that cannot work, before anything is started or written."""
    if name not in BACKENDS:
        raise ConfigError(f"--backend must be one of {', '.join(BACKENDS)}, got {name!r}")
    if address is not None and name != "ray":
        raise ConfigError("--address needs --backend ray")
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")


def make_backend(name: str, workers: int | None = None, address: str | None = None):
    check_backend(name, workers, address)
    return RayBackend(workers, address) if name == "ray" else LocalPool(workers)
