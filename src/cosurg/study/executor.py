"""Executors: where a sweep's or a power analysis's studies run, chosen by name.

An :class:`Executor` maps a picklable function over a list of tasks and yields
``(index, result)`` as each finishes (any order); a task's exception propagates from
the iterator. Every result is a function of its task alone, so the executor never
changes a number, only the wall time. :func:`check_executor` is the conformance
check every registered executor passes.

* ``local``: ``workers`` processes of this machine (:func:`process_pool`: ``spawn``
  context, the workers die with the parent; the same pool as
  :func:`cosurg.study.runner.run_study`'s), or this process for ``workers = 1``. On an
  exception the queued work is cancelled and the workers end (:func:`stop_pool`).
* ``ray``: a Ray cluster (the ``cosurg[ray]`` extra): ``ray.init(address=ADDR)``
  for ``host:port`` or ``auto``, or, without an address, a local one of ``workers``
  CPUs with no dashboard and no usage statistics. An address that does not answer
  is a :class:`~cosurg.errors.ConfigError` before any work.

A local Ray cluster listens on 127.0.0.1 only. Ray (2.61) binds its gRPC servers to
every interface and turns a ``node_ip_address`` of 127.0.0.1 into the machine's
address, so options cannot do it: the calling thread moves into a network namespace
of its own that has only a loopback interface (``unshare(CLONE_NEWNET)``, which needs
root, i.e. CAP_SYS_ADMIN), Ray's processes start there, and the thread returns to its
namespace when the executor closes. Without that right, start a cluster yourself and
pass its address.
"""

from __future__ import annotations

import ctypes
import fcntl
import multiprocessing
import os
import signal
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any, Protocol, Self

from cosurg.errors import ConfigError, ConformanceError

__all__ = [
    "EXECUTORS",
    "Executor",
    "LocalExecutor",
    "RayExecutor",
    "check_executor",
    "die_with_parent",
    "make_executor",
    "process_pool",
    "stop_pool",
]


class Executor(Protocol):
    """Runs tasks; a context manager that releases its workers on exit."""

    name: str
    workers: int

    def imap(self, fn: Callable[[Any], Any], tasks: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        """``(i, fn(tasks[i]))`` for every task, as they finish (any order)."""
        ...

    def __enter__(self) -> Self: ...

    def __exit__(self, exc_type: type[BaseException] | None, *rest: object) -> None: ...


_WATCHDOG_S = 0.5  # how often a worker checks that its parent is alive


def die_with_parent(parent_pid: int) -> None:
    """Worker initializer: exit when ``parent_pid`` dies; leave Ctrl-C to the parent.

    The kernel sends SIGKILL when the parent dies (``prctl(PR_SET_PDEATHSIG)`` on
    Linux), and a daemon thread also watches the parent's pid every 0.5 s.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        pr_set_pdeathsig = 1
        libc.prctl(pr_set_pdeathsig, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)

    def watchdog() -> None:  # also where PDEATHSIG does not exist
        while True:
            time.sleep(_WATCHDOG_S)
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=watchdog, name="cosurg-parent-watchdog", daemon=True).start()


def process_pool(workers: int) -> ProcessPoolExecutor:
    """``workers`` spawn-context processes that die with this one (:func:`die_with_parent`)."""
    return ProcessPoolExecutor(
        max_workers=workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=die_with_parent,
        initargs=(os.getpid(),),
    )


def stop_pool(ex: ProcessPoolExecutor) -> None:
    """Cancel ``ex``'s queued work and end its workers now, without hanging the exit.

    A worker terminated while it sends a result leaves the pool's manager thread
    blocked in ``recv()`` on a half-written message: this process holds the result
    pipe's write end too, so no end-of-file comes, and the interpreter joins that
    thread at exit forever (CPython 3.11; measured: 2 hangs in 25 SIGTERMs of a
    2-worker study under load before this fix, 0 in 60 after it, under ``make test``).
    Once the workers are dead, closing that write end (a private attribute; no public
    API reaches it) gives the reader its end-of-file, and the pool ends as broken.
    """
    pool: Any = ex  # the private parts below are not in typeshed
    procs = list((pool._processes or {}).values())
    manager, results = pool._executor_manager_thread, pool._result_queue
    ex.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        p.terminate()
    for p in procs:
        p.join(timeout=2.0)
        if p.is_alive():
            p.kill()
            p.join(timeout=2.0)
    if results is not None:
        results._writer.close()
    if manager is not None:
        manager.join(timeout=5.0)


class LocalExecutor:
    """``workers`` local processes (1: this process), at most 2 x workers tasks in flight."""

    name = "local"

    def __init__(self, workers: int = 2) -> None:
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ConfigError(f"executor local: workers must be an integer >= 1, got {workers!r}")
        self.workers = workers
        self._ex: ProcessPoolExecutor | None = None

    def __enter__(self) -> Self:
        if self.workers > 1:
            self._ex = process_pool(self.workers)
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *rest: object) -> None:
        ex, self._ex = self._ex, None
        if ex is None:
            return
        if exc_type is None:
            ex.shutdown(wait=True)
        else:  # Ctrl-C or an error: nothing keeps running
            stop_pool(ex)

    def imap(self, fn: Callable[[Any], Any], tasks: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        if self._ex is None:
            for i, task in enumerate(tasks):
                yield i, fn(task)
            return
        pending: dict[Future[Any], int] = {}
        todo = iter(enumerate(tasks))
        for i, task in todo:
            pending[self._ex.submit(fn, task)] = i
            if len(pending) >= 2 * self.workers:
                break
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                i = pending.pop(fut)
                yield i, fut.result()
                nxt = next(todo, None)
                if nxt is not None:
                    pending[self._ex.submit(fn, nxt[1])] = nxt[0]


def _check_address(address: str) -> None:
    """A ``host:port`` that accepts a TCP connection within 3 s, else ConfigError."""
    host, sep, port = address.rpartition(":")
    if address.startswith("ray://"):
        host, sep, port = address[len("ray://") :].rpartition(":")
    if not sep or not port.isdigit():
        raise ConfigError(f"--ray-address: {address!r}; expected HOST:PORT or 'auto'")
    try:
        socket.create_connection((host, int(port)), timeout=3.0).close()
    except OSError as e:
        raise ConfigError(f"--ray-address: {address}: no Ray cluster answers there ({e})") from None


_CLONE_NEWNET = 0x40000000
_SIOCSIFFLAGS = 0x8914
_IFF_UP_LOOPBACK_RUNNING = 0x1 | 0x8 | 0x40


class _LoopbackNamespace:
    """This thread (and the processes it starts) in a new network namespace with only
    ``lo`` up; :meth:`leave` returns it to the namespace it came from."""

    def __init__(self) -> None:
        libc = ctypes.CDLL(None, use_errno=True)
        saved = os.open("/proc/thread-self/ns/net", os.O_RDONLY)
        if libc.unshare(_CLONE_NEWNET) != 0:
            err = ctypes.get_errno()
            os.close(saved)
            raise ConfigError(
                "executor ray: a local Ray cluster is confined to a network namespace of its "
                f"own so that it listens on 127.0.0.1 only; that needs root ({os.strerror(err)}). "
                "Start a cluster yourself and pass --ray-address HOST:PORT"
            )
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            ifr = struct.pack("16sH14x", b"lo", _IFF_UP_LOOPBACK_RUNNING)
            fcntl.ioctl(s.fileno(), _SIOCSIFFLAGS, ifr)
        self._libc, self._saved = libc, saved

    def leave(self) -> None:
        if self._saved < 0:
            return
        if self._libc.setns(self._saved, _CLONE_NEWNET) != 0:
            raise OSError(ctypes.get_errno(), "setns: cannot return to the network namespace")
        os.close(self._saved)
        self._saved = -1


class RayExecutor:
    """A Ray cluster: ``address`` ``host:port`` or ``auto``, or None for a local one.

    Raises:
        ConfigError: Ray is not installed, or the address does not answer.
    """

    name = "ray"

    def __init__(self, workers: int = 2, address: str | None = None) -> None:
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ConfigError(f"executor ray: workers must be an integer >= 1, got {workers!r}")
        try:
            import ray  # noqa: F401
        except ImportError:
            raise ConfigError(
                "executor ray: Ray is not installed; pip install 'cosurg[ray]'"
            ) from None
        if address is not None and address != "auto":
            _check_address(address)
        self.workers = workers
        self.address = address
        self._started = False
        self._netns: _LoopbackNamespace | None = None

    def __enter__(self) -> Self:
        import ray

        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no traffic off this machine
        # a loaded machine starts Ray's agents slowly (default 30 s)
        os.environ.setdefault("RAY_agent_register_timeout_ms", "120000")
        if ray.is_initialized():
            return self
        try:
            if self.address is None:
                self._netns = _LoopbackNamespace()
                ray.init(
                    num_cpus=self.workers,
                    include_dashboard=False,
                    log_to_driver=False,
                    configure_logging=False,
                )
            else:
                ray.init(address=self.address, log_to_driver=False, configure_logging=False)
        except (ConnectionError, RuntimeError) as e:
            self._leave()
            where = self.address or "a local cluster"
            raise ConfigError(f"--ray-address: {where}: cannot connect ({e})") from None
        except BaseException:
            self._leave()
            raise
        self._started = True
        return self

    def _leave(self) -> None:
        if self._netns is not None:
            self._netns.leave()
            self._netns = None

    def __exit__(self, exc_type: type[BaseException] | None, *rest: object) -> None:
        if self._started:
            import ray

            ray.shutdown()
            self._started = False
        self._leave()

    def imap(self, fn: Callable[[Any], Any], tasks: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        import ray

        remote = ray.remote(num_cpus=1, max_retries=0)(fn)
        window = 2 * max(1, int(ray.cluster_resources().get("CPU", self.workers)))
        pending: dict[Any, int] = {}
        todo = iter(enumerate(tasks))
        for i, task in todo:
            pending[remote.remote(task)] = i
            if len(pending) >= window:
                break
        try:
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    i = pending.pop(ref)
                    yield i, ray.get(ref)
                    nxt = next(todo, None)
                    if nxt is not None:
                        pending[remote.remote(nxt[1])] = nxt[0]
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)


EXECUTORS: dict[str, Callable[..., Executor]] = {"local": LocalExecutor, "ray": RayExecutor}
"""The executors by name."""


def make_executor(name: str, workers: int = 2, address: str | None = None) -> Executor:
    """The executor ``name`` (``local`` | ``ray``); ``address`` is Ray's only.

    Raises:
        ConfigError: unknown name, an address for ``local``, Ray missing or unreachable.
    """
    if name not in EXECUTORS:
        raise ConfigError(f"--executor: {name!r}; expected one of {tuple(EXECUTORS)}")
    if name == "local":
        if address is not None:
            raise ConfigError("--ray-address: only with --executor ray")
        return LocalExecutor(workers)
    return RayExecutor(workers, address)


def _square(x: int) -> int:
    """The conformance check's task (module level: every executor can ship it)."""
    if x < 0:
        raise ValueError(f"negative: {x}")
    return x * x


def check_executor(executor: Executor, n: int = 7) -> None:
    """Conformance: every task once with its own result, errors propagate, empty is empty.

    ``executor`` must be entered (inside its ``with``).

    Raises:
        ConformanceError: naming the sub-check that failed.
    """
    got = dict(executor.imap(_square, list(range(n))))
    if got != {i: i * i for i in range(n)}:
        raise ConformanceError(f"executor {executor.name}: imap results {got}, expected squares")
    if list(executor.imap(_square, [])):
        raise ConformanceError(f"executor {executor.name}: imap of no tasks yielded results")
    try:
        list(executor.imap(_square, [1, -1, 2]))
    except Exception as e:  # Ray wraps it in a RayTaskError that is also a ValueError
        if "negative: -1" not in str(e):
            raise ConformanceError(
                f"executor {executor.name}: a task's error came back as {e!r}"
            ) from None
    else:
        raise ConformanceError(f"executor {executor.name}: a failing task raised nothing")
