"""Fixtures: a real ROS 1 master on a free loopback port, and served simulated arms.

The master is Debian's ``rosmaster`` in-process (not ``roscore``, whose rosout
listens on every address), bound to 127.0.0.1, one per test process (rospy
allows one node per process, so the master lives for the session).
"""

from __future__ import annotations

import itertools
import os
import socket
import subprocess
import sys
from collections.abc import Iterator

import pytest

DEBIAN = "/usr/lib/python3/dist-packages"
_counter = itertools.count(1)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="session")
def ros_master() -> Iterator[str]:
    """ROS_MASTER_URI of a real rosmaster on 127.0.0.1 (env set for this process)."""
    if DEBIAN not in sys.path:
        sys.path.append(DEBIAN)
    try:
        import rosmaster.master
        import rospy  # noqa: F401
    except ImportError as err:
        why = f"ROS 1 not installed ({err}): run 'make ros'"
        print(f"\nSKIP ROS 1 tests: {why}")
        pytest.skip(why)
    port = free_port()
    uri = f"http://127.0.0.1:{port}"
    os.environ.update(ROS_MASTER_URI=uri, ROS_IP="127.0.0.1", ROS_HOSTNAME="127.0.0.1")
    master = rosmaster.master.Master(port)
    master.start()
    yield uri
    master.stop()


class Served:
    """A ``serve-crtk`` process (ROS 1) for one test."""

    def __init__(self, namespace: str, *args: str) -> None:
        self.namespace = namespace
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "cosurg.cli",
                "serve-crtk",
                "--ros",
                "1",
                "--namespace",
                namespace,
                *args,
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )

    def kill(self) -> str:
        """Kill the server now (SIGKILL); returns its log."""
        if self.proc.poll() is None:
            self.proc.kill()
        out, _ = self.proc.communicate(timeout=10)
        return out

    def stop(self) -> str:
        """Stop the server (SIGTERM); returns its log."""
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            out, _ = self.proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            return self.kill()
        return out


@pytest.fixture
def serve(ros_master: str) -> Iterator:
    """``serve(*args, namespace=None)`` starts a served kinematic PSM; stopped after the test."""
    started: list[Served] = []

    def start(*args: str, namespace: str | None = None) -> Served:
        ns = namespace or f"PSM{100 + next(_counter)}"
        s = Served(ns, *args)
        started.append(s)
        return s

    yield start
    for s in started:
        s.stop()
