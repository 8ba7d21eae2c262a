"""Executors: the conformance check on every registered one; same results whatever runs them."""

from __future__ import annotations

import fcntl
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cosurg.errors import ConfigError, ConformanceError
from cosurg.lfd import IRLConfig
from cosurg.study.executor import (
    EXECUTORS,
    LocalExecutor,
    RayExecutor,
    check_executor,
    make_executor,
)
from cosurg.study.paths import learn_paths
from cosurg.study.protocol import StudyConfig
from cosurg.study.summary import StudySummary, StudyTask, run_summary_study
from cosurg.task.config import TaskConfig


def _tiny(seed: int) -> StudyConfig:
    """3 trials of at most 1 s (1 participant, path 1, task 1), cheap IRL."""
    return StudyConfig(
        participants=1,
        seed=seed,
        paths=(1,),
        tasks=(1,),
        irl=IRLConfig(iterations=10),
        curve_episodes_deep=20,
        curve_episodes_linear=20,
        task_config=TaskConfig(time_limit_s=1.0),
    )


@pytest.fixture(scope="module")
def tasks(tmp_path_factory: pytest.TempPathFactory) -> list[StudyTask]:
    root = tmp_path_factory.getbasetemp().parent  # shared by the xdist workers
    with (root / "tiny-lfd-cache.lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        paths = learn_paths(_tiny(0), root / "tiny-lfd-cache")
    return [StudyTask(f"s{i}", _tiny(100 + i), paths) for i in range(3)]


def _result(s: StudySummary) -> str:
    """Everything but the wall time, NaN-safe, for exact comparison."""
    return repr((s.key, s.seed, s.trials, s.metrics, s.verdicts, s.effects))


def test_the_in_process_executor_conforms() -> None:
    assert set(EXECUTORS) == {"local", "ray"}
    with LocalExecutor(1) as ex:
        check_executor(ex)


class _Broken(LocalExecutor):
    def imap(self, fn, tasks):  # type: ignore[no-untyped-def]
        yield from list(super().imap(fn, tasks))[:-1]  # loses a result


def test_the_check_catches_a_lost_result() -> None:
    with _Broken(1) as ex, pytest.raises(ConformanceError, match="imap results"):
        check_executor(ex)


def test_bad_executor_choices_are_config_errors() -> None:
    with pytest.raises(ConfigError, match="--executor: 'dask'"):
        make_executor("dask")
    with pytest.raises(ConfigError, match="only with --executor ray"):
        make_executor("local", address="127.0.0.1:6379")
    with pytest.raises(ConfigError, match="workers must be an integer >= 1"):
        LocalExecutor(0)


@pytest.mark.slow
def test_local_results_do_not_depend_on_the_workers(tasks: list[StudyTask]) -> None:
    with LocalExecutor(1) as one:
        a = dict(one.imap(run_summary_study, tasks))
    with LocalExecutor(2) as two:
        check_executor(two)
        b = dict(two.imap(run_summary_study, tasks))
    assert [_result(a[i]) for i in range(3)] == [_result(b[i]) for i in range(3)]
    assert len({_result(a[i]) for i in range(3)}) == 3  # the seeds matter


def _ray_or_skip() -> None:
    try:
        import ray  # noqa: F401
    except ImportError:
        print("\nSKIP: ray is not importable (pip install 'cosurg[ray]')")
        pytest.skip("ray is not importable (pip install 'cosurg[ray]')")


@pytest.mark.slow  # importing ray takes seconds
def test_an_unreachable_ray_address_fails_before_any_work() -> None:
    _ray_or_skip()
    with pytest.raises(ConfigError, match="127.0.0.1:9: no Ray cluster answers"):
        make_executor("ray", address="127.0.0.1:9")
    with pytest.raises(ConfigError, match="expected HOST:PORT"):
        RayExecutor(address="nowhere")


@pytest.mark.slow
def test_ray_conforms_and_gives_the_local_results(tasks: list[StudyTask]) -> None:
    _ray_or_skip()
    with LocalExecutor(1) as local:
        want = dict(local.imap(run_summary_study, tasks))
    outside = [n for _, n in socket.if_nameindex()]
    with RayExecutor(workers=2) as ray_ex:
        # the local cluster runs in a network namespace that has only a loopback interface
        assert [n for _, n in socket.if_nameindex()] == ["lo"]
        check_executor(ray_ex)
        got = dict(ray_ex.imap(run_summary_study, tasks))
    assert [n for _, n in socket.if_nameindex()] == outside  # back where it was
    assert [_result(got[i]) for i in range(3)] == [_result(want[i]) for i in range(3)]


_HALF_SENT = '''
import gc, os, struct, sys, time
from concurrent.futures.process import BrokenProcessPool
from multiprocessing.queues import SimpleQueue
from cosurg.study.executor import process_pool, stop_pool

def half_sent(marker):
    """Start a 1 MiB result message, send 100 bytes of it, then hang (as if killed)."""
    results = next(o for o in gc.get_objects() if isinstance(o, SimpleQueue))
    os.write(results._writer.fileno(), struct.pack("!i", 1 << 20) + b"x" * 100)
    open(marker, "w").close()
    time.sleep(600)

if __name__ == "__main__":
    pool = process_pool(2)
    fut = pool.submit(half_sent, sys.argv[1])
    while not os.path.exists(sys.argv[1]):
        time.sleep(0.01)
    time.sleep(0.5)  # the pool's manager thread is now blocked reading the message
    t0 = time.monotonic()
    stop_pool(pool)
    assert isinstance(fut.exception(timeout=5), BrokenProcessPool), fut
    print(f"{time.monotonic() - t0:.3f}")
'''


def test_stopping_a_pool_mid_result_does_not_hang_the_exit(tmp_path: Path) -> None:
    """A worker killed while it sends a result: the stop and the interpreter's exit end.

    Without ``stop_pool``'s closing of the result pipe's write end, this process hangs
    at exit, joining a thread blocked on the rest of the message (the CI failure of
    the SIGTERM test).
    """
    script = tmp_path / "half_sent.py"
    script.write_text(_HALF_SENT)
    t0 = time.monotonic()
    proc = subprocess.run(
        [sys.executable, str(script), str(tmp_path / "sent")],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert float(proc.stdout) < 10.0  # the stop itself: terminate, join, close
    assert time.monotonic() - t0 < 60.0
