"""Worker pools for the pipelines: bounded by the machine, dying with their parent, one BLAS thread each.

A local pool has at most :data:`WORKERS_PER_CPU` workers per usable CPU (refused above, not clamped),
and every worker asks the kernel for SIGKILL when its parent dies (``PR_SET_PDEATHSIG``), so a killed
sweep leaves no orphans. The Dask executor runs the same items on a cluster.

BLAS is pinned to one thread per worker. The items' linear algebra is small (IPOPT's MUMPS on a sparse
NLP of a few thousand variables, numpy on one cycle's arrays), so the extra threads of a multi-threaded
OpenBLAS or OpenMP only spin: a transformation burned 5.4 s of CPU for 2.9 s of wall time with them and
2.9 s with one. How (threadpoolctl is not a dependency): the variables of :data:`SINGLE_THREAD_ENV`
are in each worker's environment before it imports numpy (or casadi, whose IPOPT brings its own OpenBLAS
and OpenMP); the libraries read them once, when they load. :func:`local_executor` sets them in this
process's environment (so the workers inherit them from their first instruction, and libraries this
process loads later use one thread too) and again in each worker's initializer, and starts the workers
with ``spawn``, not ``fork`` (a forked worker would inherit this process's BLAS as it is, threads
started). The command line sets them before any command imports numpy. A variable already set (by the
user) is left as it is.
A Dask worker started by ``dask worker`` (through its nanny) gets the same variables from Dask itself
(its ``distributed.nanny.pre-spawn-environ`` setting).
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

from ..errors import InputError

if TYPE_CHECKING:
    import concurrent.futures

#: local worker processes per usable CPU at most: more only queue for the same cores
WORKERS_PER_CPU = 4
#: prctl(2) option: the signal a process gets when its parent dies (linux/prctl.h)
PR_SET_PDEATHSIG = 1
#: thread counts read by OpenBLAS, OpenMP runtimes and MKL when they load: one thread per worker
SINGLE_THREAD_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def pin_blas_threads(environ=None) -> None:
    """Set :data:`SINGLE_THREAD_ENV` in ``environ`` (default ``os.environ``) where not set already.

    Takes effect for the libraries loaded after it: call it before numpy is imported.
    """
    environ = os.environ if environ is None else environ
    for name, value in SINGLE_THREAD_ENV.items():
        environ.setdefault(name, value)


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask where the system has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def max_workers() -> int:
    """The most local worker processes a pool may have: :data:`WORKERS_PER_CPU` x :func:`usable_cpus`."""
    return WORKERS_PER_CPU * usable_cpus()


def check_workers(workers) -> int:
    """``workers`` as an int in 1 .. :func:`max_workers`; anything else is an :class:`InputError`
    (refused, not clamped: a count far above the machine is a typo, and a silent clamp hides it)."""
    limit = max_workers()
    if isinstance(workers, bool) or not isinstance(workers, int) or not 1 <= workers <= limit:
        raise InputError(f"the number of worker processes must be between 1 and {limit} ({WORKERS_PER_CPU} per "
                         f"CPU, {usable_cpus()} CPU(s) here), got {workers}")
    return workers


def _die_with_parent(parent_pid: int) -> None:
    """Worker initializer: the kernel kills this worker when its parent dies (PR_SET_PDEATHSIG), so a
    killed sweep leaves no orphans; a worker whose parent is already gone exits at once."""
    import ctypes
    import signal

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):  # not Linux: the pool's own shutdown is all there is
        pass
    try:
        os.kill(parent_pid, 0)
    except ProcessLookupError:
        os._exit(1)
    except PermissionError:
        pass


def _start_worker(parent_pid: int) -> None:
    """Worker initializer: one BLAS thread (:func:`pin_blas_threads`, before anything imports numpy:
    unpickling this function imports only this module and :mod:`dynotools.errors`), then
    :func:`_die_with_parent`."""
    pin_blas_threads()
    _die_with_parent(parent_pid)


def local_executor(workers: int) -> concurrent.futures.ProcessPoolExecutor:
    """A process pool of ``workers`` (checked by :func:`check_workers`), started with ``spawn``, whose
    workers run BLAS on one thread and die with this process (see the module docstring; this process's
    environment gets :data:`SINGLE_THREAD_ENV` where unset)."""
    import concurrent.futures
    import multiprocessing

    workers = check_workers(workers)
    pin_blas_threads()
    return concurrent.futures.ProcessPoolExecutor(max_workers=workers,
                                                  mp_context=multiprocessing.get_context("spawn"),
                                                  initializer=_start_worker, initargs=(os.getpid(),))


def dask_executor(address: str):
    """A ``concurrent.futures.Executor`` on a Dask distributed cluster at ``address`` (and its client)."""
    try:
        from distributed import Client
    except ImportError:
        raise InputError("a Dask scheduler needs the 'distributed' package: pip install 'dask[distributed]'") \
            from None
    try:
        client = Client(address, timeout=5)
    except (OSError, TimeoutError, ValueError, TypeError) as err:
        raise InputError(f"Dask scheduler {address}: cannot connect: {err}") from None
    return client.get_executor(pure=False), client
