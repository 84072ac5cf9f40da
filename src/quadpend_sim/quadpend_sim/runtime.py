"""Process-wide numeric runtime settings shared by every node and the headless runner."""

from __future__ import annotations

import functools
import os
import signal

#: a node that gets this signal writes every thread's Python stack to its stderr (its log under ``quadpend run``),
#: whatever its main thread is doing, native code included: ``kill -USR1 <pid>`` shows where a node hangs, and the
#: launcher sends it before it SIGKILLs a node that did not stop
STACK_DUMP_SIGNAL = signal.SIGUSR1


def dump_stacks_on_signal() -> None:
    """Have :data:`STACK_DUMP_SIGNAL` dump every thread's stack in this process to file descriptor 2
    (``faulthandler``'s handler is a C one: it does not wait, as a Python handler does, for the main thread to come
    back from native code).

    Ignored first: faulthandler puts back the handler it replaced when Python finalises, and the default action
    of SIGUSR1 ends the process, so a node stuck in exit-time native code (DDS teardown) would die of the
    launcher's request for its stacks instead of waiting for the SIGKILL.
    """
    import faulthandler

    signal.signal(STACK_DUMP_SIGNAL, signal.SIG_IGN)
    faulthandler.register(STACK_DUMP_SIGNAL, file=2, all_threads=True)


@functools.cache
def single_threaded_blas() -> None:
    """Limit the BLAS library numpy and scipy loaded (OpenBLAS) to one thread in this process, once.

    quadpend's matrices are 8 x 8 to 30 x 30: OpenBLAS's worker threads cost more to wake than they save,
    and they spin on the other core. Measured on the 2-core machine (docs/performance.md, "BLAS threads"):
    the headless MPC-PD run takes 0.26 s of CPU for 0.17 s of wall time with the default threads, and
    0.135 s of both with one. In the node graph every process would otherwise spin its own BLAS threads
    against the other nodes. Results are unchanged (each product of these sizes runs on one thread anyway).
    """
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1, user_api="blas")


def one_blas_thread_from_the_start() -> None:
    """Ask OpenBLAS for one thread before it loads, in this process and the processes it starts (the nodes of
    ``quadpend run``, sweep workers); a value the user set is kept.

    numpy and scipy each load their own OpenBLAS, which starts a worker thread per core as it loads, before
    :func:`single_threaded_blas` can stop them. Called by the ``quadpend`` command before it imports numpy.
    Measured (docs/performance.md, "OpenBLAS's threads from the start"): a headless MPC-PD process takes 0.95 s
    of CPU instead of 1.36 s.
    """
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
