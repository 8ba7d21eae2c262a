"""The page in a process of its own, so that it never takes the control loop's GIL.

:class:`ViewerProcess` has the session API of :class:`~cosurg.live.viewer.Viewer`
(``url``, ``show_trial``, ``set_phase``, ``ask_questionnaire``, ``questionnaire_result``,
``attach_browser_source``, the ``start`` / ``ready`` / ``estop`` events, ``answers``,
``clients``, ``updates``, ``close``) and runs the real :class:`Viewer` in a spawned child
process at normal priority:

- the tool state goes through the loop's :class:`~cosurg.live.loop.LiveSlot`, made with
  ``shared=True`` (a seqlock in shared memory: the loop writes, the page reads);
- the buttons are flags in shared memory (the loop reads one int per tick, no lock);
- requests (scene, phase, questionnaire) go to the child through a queue, and the
  questionnaire's answers and the gizmo's events come back through another (a relay
  thread feeds the gizmo events to the :class:`~cosurg.operators.browser.BrowserSource`;
  both ends stamp with the system-wide ``time.monotonic``).

Why: in one process, viser's serialisation holds the GIL for milliseconds at a time.
Measured here (2 cores, load ~7.5, SCHED_FIFO, 1 kHz kinematic loop, 5 s): no viewer
0.3-0.8 % missed deadlines, p99 period error 24-50 us; the in-process viewer at 30 Hz
(no browser connected) 26.5-27.4 % missed, p99 3.4-6.6 ms.

The child dies with its parent (``PR_SET_PDEATHSIG`` and a watchdog on the parent's pid).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import sys
import threading
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from cosurg.errors import ConfigError
from cosurg.live.loop import LiveSlot

__all__ = ["SharedFlag", "ViewerProcess"]

_START, _READY, _ESTOP, _CLIENTS, _UPDATES = range(5)
_STARTUP_S = 120.0  # viser's first import and bind, on a loaded machine


class SharedFlag:
    """A ``threading.Event``-like flag in shared memory (set, clear, is_set)."""

    def __init__(self, cells: Any, index: int) -> None:
        self._a = np.frombuffer(cells, dtype=np.int64)
        self._i = int(index)

    def set(self) -> None:
        self._a[self._i] = 1

    def clear(self) -> None:
        self._a[self._i] = 0

    def is_set(self) -> bool:
        return bool(self._a[self._i])


class _GizmoSink:
    """In the child: the gizmo's events, sent to the parent's BrowserSource."""

    def __init__(self, out: Any) -> None:
        self._out = out

    def push(self, position_mm: Any) -> None:
        p = np.asarray(position_mm, dtype=np.float64).reshape(3)
        self._out.put(("push", (float(p[0]), float(p[1]), float(p[2])), time.monotonic()))

    def set_connected(self, connected: bool) -> None:
        self._out.put(("connected", bool(connected), time.monotonic()))


def _child(
    parent_pid: int,
    args: tuple[Any, ...],
    kw: dict[str, Any],
    cells: Any,
    requests: Any,
    answers: Any,
    gizmo: Any,
    reply: Any,
) -> None:
    from cosurg.study.executor import die_with_parent

    die_with_parent(parent_pid)
    try:
        from cosurg.live.viewer import Viewer

        v = Viewer(*args, **kw)
    except Exception as exc:  # noqa: BLE001 - reported to the parent in one line
        reply.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    v.start_event = SharedFlag(cells, _START)  # type: ignore[assignment]
    v.ready_event = SharedFlag(cells, _READY)  # type: ignore[assignment]
    v.estop_event = SharedFlag(cells, _ESTOP)  # type: ignore[assignment]
    v.answers = answers
    reply.send(("ok", v.host, v.port))
    counts = np.frombuffer(cells, dtype=np.int64)
    try:
        while True:
            try:
                name, a, k = requests.get(timeout=0.05)
            except queue.Empty:
                name, a, k = "", (), {}
            counts[_CLIENTS], counts[_UPDATES] = v.clients, v.updates
            if name == "close":
                break
            if name == "attach_browser_source":
                v.attach_browser_source(_GizmoSink(gizmo), *a)
            elif name:
                getattr(v, name)(*a, **k)
    finally:
        v.close()


class ViewerProcess:
    """:class:`~cosurg.live.viewer.Viewer` in a child process; same arguments and API.

    ``slot`` must be a ``LiveSlot(..., shared=True)``.

    Raises:
        ConfigError: the slot is not shared, or the page could not start (viser missing,
            the port unusable): the child's error, in one line.
    """

    def __init__(self, frame: Any, workspace: Any, slot: LiveSlot, **kw: Any) -> None:
        if getattr(slot, "_raw", None) is None:
            raise ConfigError("ViewerProcess: the slot must be LiveSlot(horizon, shared=True)")
        ctx = mp.get_context("spawn")
        self._cells = ctx.RawArray("q", 8)
        self.start_event = SharedFlag(self._cells, _START)
        self.ready_event = SharedFlag(self._cells, _READY)
        self.estop_event = SharedFlag(self._cells, _ESTOP)
        self.answers: Any = ctx.Queue()
        self._requests: Any = ctx.Queue()
        self._gizmo: Any = ctx.Queue()
        self._source: Any = None
        self._relay: threading.Thread | None = None
        self._closed = False
        mine, theirs = ctx.Pipe(duplex=False)
        self._proc = ctx.Process(
            target=_child,
            args=(
                os.getpid(),
                (frame, workspace, slot),
                kw,
                self._cells,
                self._requests,
                self.answers,
                self._gizmo,
                theirs,
            ),
            name="cosurg-page",
            daemon=True,
        )
        self._proc.start()
        theirs.close()
        if not mine.poll(_STARTUP_S):
            self._proc.kill()
            raise ConfigError(f"the page did not start within {_STARTUP_S:.0f} s")
        try:
            msg = mine.recv()
        except EOFError:
            msg = ("error", f"the page's process exited (code {self._proc.exitcode})")
        mine.close()
        if msg[0] != "ok":
            self._proc.join(5.0)
            raise ConfigError(f"the page could not start: {msg[1]}")
        self.host, self.port = str(msg[1]), int(msg[2])

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    @property
    def clients(self) -> int:
        return int(np.frombuffer(self._cells, dtype=np.int64)[_CLIENTS])

    @property
    def updates(self) -> int:
        return int(np.frombuffer(self._cells, dtype=np.int64)[_UPDATES])

    def _send(self, name: str, *a: Any, **k: Any) -> None:
        if not self._closed:
            self._requests.put((name, a, k))

    def show_trial(self, scene: Any) -> None:
        """See :meth:`Viewer.show_trial <cosurg.live.viewer.Viewer.show_trial>`."""
        self._send("show_trial", scene)

    def set_phase(self, *a: Any, **k: Any) -> None:
        """See :meth:`Viewer.set_phase <cosurg.live.viewer.Viewer.set_phase>` (same arguments)."""
        self._send("set_phase", *a, **k)

    def ask_questionnaire(self, modes: Sequence[str], note: str = "") -> None:
        """Show the questionnaire; submissions arrive in :attr:`answers`."""
        self._send("ask_questionnaire", tuple(modes), note)

    def questionnaire_result(self, ok: bool, message: str) -> None:
        self._send("questionnaire_result", bool(ok), str(message))

    def attach_browser_source(self, source: Any, handle_mm: Any) -> None:
        """The page's gizmo drives ``source`` (a BrowserSource in this process)."""
        self._source = source
        self._send("attach_browser_source", np.asarray(handle_mm, dtype=np.float64))
        self._relay = threading.Thread(target=self._relay_gizmo, name="cosurg-gizmo", daemon=True)
        self._relay.start()

    def _relay_gizmo(self) -> None:
        while not self._closed:
            try:
                kind, value, t = self._gizmo.get(timeout=0.1)
            except queue.Empty:
                continue
            except (EOFError, OSError):
                return
            if kind == "push":
                self._source.push(value, t)
            else:
                self._source.set_connected(value)

    def close(self) -> None:
        """Stop the page's process (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._requests.put(("close", (), {}))
        except (OSError, ValueError):
            pass
        self._proc.join(10.0)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(5.0)
        if self._relay is not None:
            self._relay.join(1.0)
        for q in (self._requests, self._gizmo, self.answers):
            q.cancel_join_thread()
            q.close()
        if self._proc.exitcode not in (0, None):
            code = self._proc.exitcode
            print(f"cosurg live: the page's process exited with {code}", file=sys.stderr)
