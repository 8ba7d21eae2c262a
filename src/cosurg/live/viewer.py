"""The participant's page: a viser 3-D scene and panel, on its own thread.

The scene is drawn in the PSM base frame (the RCM at the origin) in metres, the way
the robot sees it: the PSM from :class:`~cosurg.robot.PSMKinematics` (shaft through
the RCM, wrist, jaws), the RCM, the workspace box, the reference path the
participant must follow, the start and the target, the tool tip with a short trail
and, in ``auto``, the autonomy's planned path and Algorithm 2's predicted motion.
The panel shows the mode, the trial number, the time and alpha as a gauge in the
colour of the fuzzy rule set, the Start, Ready and e-stop buttons, the
instructions and, at the end, the questionnaire.

Threads. The control loop never calls viser: it writes each tick into a
:class:`~cosurg.live.loop.LiveSlot` (latest value, no lock). The viewer's thread
wakes at ``rate_hz`` (<= 30 Hz), copies the slot, and sends one batched update
(``server.atomic()``). The session's calls (:meth:`Viewer.show_trial`,
:meth:`Viewer.set_phase`, ...) only store the latest request; the viewer's thread
applies it. Button clicks arrive on viser's threads and set :class:`threading.Event`
flags or fill a queue. A slow or absent browser therefore never delays the loop.

The server binds 127.0.0.1 unless told otherwise (viser's default is 0.0.0.0) and
:attr:`Viewer.port` is the port it really took (viser moves on when one is taken).
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cosurg.errors import ConfigError
from cosurg.live.loop import LiveSlot

FloatArray = NDArray[np.float64]

__all__ = ["LIKERT_CHOICES", "RULE_COLOURS", "Viewer", "box_edges", "psm_segments"]

MAX_RATE_HZ = 30.0
TRAIL_S = 2.0
RULE_NAMES = ("conservative", "moderate", "aggressive")
RULE_COLOURS: dict[int, tuple[int, int, int]] = {
    -1: (134, 142, 150),  # no rule set (modes none / simple)
    0: (64, 192, 87),  # conservative: green
    1: (250, 176, 5),  # moderate: amber
    2: (250, 82, 82),  # aggressive: red
}
LIKERT_CHOICES: tuple[str, ...] = (
    "- choose -",
    "1 strongly disagree",
    "2 disagree",
    "3 neutral",
    "4 agree",
    "5 strongly agree",
)
MODE_TITLES = {
    "none": "no assistance",
    "simple": "fixed sharing (alpha = 0.5)",
    "auto": "adaptive sharing (fuzzy)",
}

_SHAFT_ABOVE_RCM_M = 0.12
_JAW_OPEN_RAD = 0.35


def psm_segments(q: FloatArray) -> FloatArray:
    """(5, 2, 3) line segments of the PSM at joints ``q`` (6,), base frame [m].

    Segments: shaft (from above the RCM through it to the wrist), wrist link
    (frame 4 to frame 6), and the two jaws (frame 6 to the tip, opened by a fixed
    angle about the wrist-yaw axis), plus the part of the shaft outside the body.
    """
    from cosurg.robot.psm import frames

    F = frames(np.asarray(q, dtype=np.float64))
    o4, o6, tip = F[3, :3, 3], F[5, :3, 3], F[6, :3, 3]
    axis = o4 / max(float(np.linalg.norm(o4)), 1e-9)
    top = -_SHAFT_ABOVE_RCM_M * axis
    jaw = tip - o6
    z6 = F[5, :3, 2]
    c, s = math.cos(_JAW_OPEN_RAD / 2), math.sin(_JAW_OPEN_RAD / 2)
    cross = np.cross(z6, jaw)
    j1 = jaw * c + cross * s
    j2 = jaw * c - cross * s
    return np.array([[top, np.zeros(3)], [np.zeros(3), o4], [o4, o6], [o6, o6 + j1], [o6, o6 + j2]])


def box_edges(centre: FloatArray, size: FloatArray) -> NDArray[np.float32]:
    """(12, 2, 3) edges of an axis-aligned box (centre, size in the same units)."""
    corners = np.array([[i, j, k] for i in (-0.5, 0.5) for j in (-0.5, 0.5) for k in (-0.5, 0.5)])
    pts = np.asarray(centre) + corners * np.asarray(size)
    pairs = [
        (a, b)
        for a in range(8)
        for b in range(a + 1, 8)
        if np.count_nonzero(corners[a] != corners[b]) == 1
    ]
    return np.array([[pts[a], pts[b]] for a, b in pairs], dtype=np.float32)


def _polyline_segments(points: FloatArray, max_points: int = 400) -> FloatArray:
    p = np.asarray(points, dtype=np.float64)
    if len(p) > max_points:
        idx = np.unique(np.linspace(0, len(p) - 1, max_points).round().astype(int))
        p = p[idx]
    return np.stack([p[:-1], p[1:]], axis=1)


@dataclass(frozen=True, eq=False)
class TrialScene:
    """The static part of the scene for one trial (task frame, mm)."""

    reference_mm: FloatArray
    planned_mm: FloatArray | None
    start_mm: FloatArray
    target_mm: FloatArray
    target_radius_mm: float


class Viewer:
    """The viser page of a live session (see the module docstring).

    Args:
        frame: the :class:`~cosurg.task.mapping.TaskFrame` (task mm -> base m).
        workspace: the task's :class:`~cosurg.workspace.Workspace`.
        slot: the loop's latest-value slot.
        host: address to bind (127.0.0.1).
        port: port to ask for; viser takes the next free one if it is taken.
        rate_hz: page update rate [Hz], at most 30.
        title: the panel's title.
    """

    def __init__(
        self,
        frame: Any,
        workspace: Any,
        slot: LiveSlot,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        rate_hz: float = MAX_RATE_HZ,
        title: str = "cosurg: shared control",
    ) -> None:
        if not (0.0 < rate_hz <= MAX_RATE_HZ):
            raise ConfigError(f"viewer rate_hz: expected 0 < rate <= 30 Hz, got {rate_hz}")
        try:
            import viser
        except ImportError:
            raise ConfigError(
                "the page needs viser: pip install 'cosurg[live]' (or make test)"
            ) from None

        self.frame = frame
        self.workspace = workspace
        self.slot = slot
        self.rate_hz = float(rate_hz)
        self.start_event = threading.Event()
        self.ready_event = threading.Event()
        self.estop_event = threading.Event()
        self.answers: queue.Queue[dict[tuple[str, str], int]] = queue.Queue()
        self.updates = 0
        self.clients = 0
        self._lock = threading.Lock()  # guards the pending requests (not the slot)
        self._pending_scene: TrialScene | None = None
        self._pending_phase: dict[str, Any] | None = None
        self._pending_q: tuple[Sequence[str], str] | None = None
        self._pending_q_result: tuple[bool, str] | None = None
        self._phase: dict[str, Any] = {"text": "", "trial": "", "mode": "", "state": "idle"}
        self._browser_source: Any = None
        self._gizmo: Any = None
        self._push_gizmo: Any = None
        self._stop = threading.Event()
        self.server = server = viser.ViserServer(host=host, port=port, verbose=False)
        self.host = server.get_host()
        self.port = int(server.get_port())
        server.gui.configure_theme(
            control_width="medium",
            dark_mode=True,
            show_logo=False,
            show_share_button=False,
            brand_color=(34, 139, 230),
        )
        server.gui.main_panel.dock_right()
        server.scene.set_up_direction("+z")
        c = self._box_centre_m()
        server.initial_camera.position = (c[0] + 0.10, c[1] - 0.15, c[2] + 0.10)
        server.initial_camera.look_at = (c[0], c[1], c[2] + 0.01)

        @server.on_client_connect
        def _(_client: Any) -> None:
            self.clients += 1

        @server.on_client_disconnect
        def _(_client: Any) -> None:
            self.clients = max(0, self.clients - 1)

        self._build_static()
        self._build_panel()
        self._thread = threading.Thread(target=self._run, name="cosurg-viewer", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    # ------------------------------------------------------------- session API
    def show_trial(self, scene: TrialScene) -> None:
        """Draw a trial's paths, start and target (applied by the viewer's thread)."""
        with self._lock:
            self._pending_scene = scene

    def set_phase(
        self,
        state: str,
        text: str,
        trial: str = "",
        mode: str = "",
        *,
        start: bool = False,
        ready: bool = False,
    ) -> None:
        """Set the panel's phase: instructions ``text``, which buttons are enabled."""
        with self._lock:
            self._pending_phase = {
                "state": state,
                "text": text,
                "trial": trial,
                "mode": mode,
                "start": start,
                "ready": ready,
            }

    def ask_questionnaire(self, modes: Sequence[str], note: str = "") -> None:
        """Show the questionnaire for ``modes``; submissions arrive in :attr:`answers`."""
        with self._lock:
            self._pending_q = (tuple(modes), note)

    def questionnaire_result(self, ok: bool, message: str) -> None:
        """Tell the page whether the submitted answers were stored."""
        with self._lock:
            self._pending_q_result = (ok, message)

    def attach_browser_source(self, source: Any, handle_mm: FloatArray) -> None:
        """Add the transform gizmo that drives a :class:`~cosurg.operators.browser.BrowserSource`.

        The gizmo's position in the task frame [mm] is pushed as the handle position; it
        is put on the start of every trial shown (and pushed, so the stream is fresh).
        """
        self._browser_source = source
        p = self.frame.to_base_m(np.asarray(handle_mm, dtype=np.float64))
        gizmo = self.server.scene.add_transform_controls(
            "/handle", scale=0.04, position=tuple(p), disable_rotations=True
        )
        self._gizmo = gizmo

        def push() -> None:
            source.push(self.frame.to_task_mm(np.asarray(gizmo.position, dtype=np.float64)))

        self._push_gizmo = push

        @gizmo.on_update
        def _(_event: Any) -> None:
            push()

        @self.server.on_client_connect
        def _(_client: Any) -> None:
            source.set_connected(True)
            push()

        @self.server.on_client_disconnect
        def _(_client: Any) -> None:
            source.set_connected(self.clients > 0)

    def close(self, flush_s: float = 0.3) -> None:
        """Stop the thread, apply what was still pending (the last phase, the questionnaire's
        result), give the page ``flush_s`` [s] to receive it, and stop the server. Idempotent."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join(timeout=2.0)
        if not self._thread.is_alive():
            self._apply_requests()
            if self.clients:
                time.sleep(flush_s)
        self.server.stop()

    # ------------------------------------------------------------- building
    def _box_centre_m(self) -> FloatArray:
        ws = self.workspace
        return np.asarray(self.frame.to_base_m(0.5 * (ws.lo_mm + ws.hi_mm)), dtype=np.float64)

    def _build_static(self) -> None:
        s = self.server.scene
        ws = self.workspace
        c = self._box_centre_m()
        size = np.asarray(ws.hi_mm - ws.lo_mm, dtype=np.float64) / 1000.0
        s.configure_default_lights(True, cast_shadow=False)
        s.add_line_segments("/workspace", box_edges(c, size), (120, 160, 220), thickness=0.0006)
        s.add_icosphere("/rcm", radius=0.004, color=(255, 140, 0))
        s.add_label("/rcm/label", "RCM", position=(0.0, 0.0, 0.01))
        self._ref = s.add_line_segments(
            "/reference", np.zeros((1, 2, 3)), (230, 230, 230), thickness=0.0012
        )
        self._plan = s.add_line_segments(
            "/planned", np.zeros((1, 2, 3)), (64, 192, 87), thickness=0.0008, visible=False
        )
        self._start = s.add_icosphere("/start", radius=0.0015, color=(34, 139, 230))
        self._target = s.add_icosphere("/target", radius=0.003, color=(250, 82, 82), opacity=0.6)
        self._tool = s.add_icosphere("/tool", radius=0.0018, color=(255, 212, 59))
        self._trail = s.add_line_segments(
            "/trail", np.zeros((1, 2, 3)), (255, 212, 59), thickness=0.0008
        )
        self._pred = s.add_point_cloud(
            "/predicted",
            np.zeros((1, 3)),
            (190, 75, 219),
            point_size=0.0015,
            point_shape="circle",
            visible=False,
        )
        self._psm = s.add_line_segments(
            "/psm", np.zeros((5, 2, 3)), (205, 205, 215), thickness=0.0045
        )
        n_trail = max(2, int(TRAIL_S * self.rate_hz))
        self._trail_buf = np.zeros((n_trail, 3))
        self._trail_n = 0

    def _build_panel(self) -> None:
        g = self.server.gui
        self._md_title = g.add_markdown("**cosurg** &nbsp; human-robot shared control")
        self._md_status = g.add_markdown("Waiting for the session to start ...")
        self._alpha_bar = g.add_progress_bar(0.0, color="gray")
        self._md_alpha = g.add_markdown("alpha (robot's share): -")
        self._btn_start = g.add_button("Start", color="green", icon=None, disabled=True)
        self._btn_ready = g.add_button("Ready", color="blue", disabled=True, visible=False)
        self._btn_estop = g.add_button("E-STOP", color="red")
        self._md_text = g.add_markdown("")
        self._q_folder = g.add_folder("Questionnaire", visible=False)
        self._q_inputs: dict[tuple[str, str], Any] = {}
        self._q_modes: tuple[str, ...] = ()

        @self._btn_start.on_click
        def _(_e: Any) -> None:
            self.start_event.set()

        @self._btn_ready.on_click
        def _(_e: Any) -> None:
            self.ready_event.set()

        @self._btn_estop.on_click
        def _(_e: Any) -> None:
            self.estop_event.set()

    def _build_questionnaire(self, modes: Sequence[str], note: str) -> None:
        from cosurg.study.protocol import LIKERT_STATEMENTS

        g = self.server.gui
        self._q_modes = tuple(modes)
        with self._q_folder:
            g.add_markdown(
                "How much do you agree? One answer per line, then **Submit**."
                + (f"\n\n{note}" if note else "")
            )
            for mode in modes:
                g.add_markdown(f"**Mode: {MODE_TITLES.get(mode, mode)}**")
                for key, statement in LIKERT_STATEMENTS.items():
                    self._q_inputs[(mode, key)] = g.add_dropdown(
                        f"{statement} ({mode})", LIKERT_CHOICES, initial_value=LIKERT_CHOICES[0]
                    )
            self._q_submit = g.add_button("Submit answers", color="green")
            self._q_msg = g.add_markdown("")

        @self._q_submit.on_click
        def _(_e: Any) -> None:
            answers: dict[tuple[str, str], int] = {}
            missing = []
            for (mode, key), h in self._q_inputs.items():
                v = str(h.value)
                if v == LIKERT_CHOICES[0]:
                    missing.append(f"{key} ({mode})")
                else:
                    answers[(mode, key)] = int(v[0])
            if missing:
                self._q_msg.content = (
                    f"**Not submitted:** {len(missing)} of {len(self._q_inputs)} lines have "
                    "no answer yet."
                )
                return
            self._q_submit.disabled = True
            self._q_msg.content = "Saving ..."
            self.answers.put(answers)

        self._q_folder.visible = True

    # ------------------------------------------------------------- the thread
    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        buf = np.zeros_like(self.slot.buf)
        last_tick = -1.0
        next_t = time.perf_counter()
        while not self._stop.is_set():
            next_t += period
            delay = next_t - time.perf_counter()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_t = time.perf_counter()
            try:
                self._apply_requests()
                got = self.slot.read(buf)
                if got is not None and got[LiveSlot.I_TICK] != last_tick:
                    last_tick = float(got[LiveSlot.I_TICK])
                    self._draw(got)
            except Exception as exc:  # a closed server during shutdown, a dropped client
                if self._stop.is_set():
                    return
                self._md_text.content = f"viewer error: {exc}"

    def _apply_requests(self) -> None:
        with self._lock:
            scene, self._pending_scene = self._pending_scene, None
            phase, self._pending_phase = self._pending_phase, None
            q, self._pending_q = self._pending_q, None
            qr, self._pending_q_result = self._pending_q_result, None
        if scene is not None:
            self._apply_scene(scene)
        if phase is not None:
            self._phase = phase
            self._btn_start.disabled = not phase["start"]
            self._btn_ready.visible = bool(phase["ready"])
            self._btn_ready.disabled = not phase["ready"]
            self._md_text.content = phase["text"]
            self._md_status.content = self._status_text(None)
        if q is not None:
            self._build_questionnaire(*q)
        if qr is not None:
            ok, msg = qr
            self._q_msg.content = ("**Thank you.** " if ok else "**Not stored:** ") + msg
            self._q_submit.disabled = ok

    def _apply_scene(self, sc: TrialScene) -> None:
        to_m = self.frame.to_base_m
        with self.server.atomic():
            self._ref.points = _polyline_segments(to_m(sc.reference_mm)).astype(np.float32)
            if sc.planned_mm is not None:
                self._plan.points = _polyline_segments(to_m(sc.planned_mm)).astype(np.float32)
                self._plan.visible = True
                self._pred.visible = True
            else:
                self._plan.visible = False
                self._pred.visible = False
            self._start.position = tuple(to_m(sc.start_mm))
            self._target.position = tuple(to_m(sc.target_mm))
            self._tool.position = tuple(to_m(sc.start_mm))
            self._trail_n = 0
            self._trail.visible = False
            if self._gizmo is not None:
                self._gizmo.position = tuple(to_m(sc.start_mm))
        if self._push_gizmo is not None:
            self._push_gizmo()

    def _status_text(self, t_s: float | None) -> str:
        ph = self._phase
        parts = [p for p in (ph.get("trial", ""), ph.get("mode", "")) if p]
        if t_s is not None:
            parts.append(f"t = {t_s:5.1f} s")
        return " &nbsp;|&nbsp; ".join(parts) if parts else "cosurg live session"

    def _draw(self, b: FloatArray) -> None:
        L = LiveSlot
        to_m = self.frame.to_base_m
        tool_m = to_m(b[L.I_TOOL : L.I_TOOL + 3])
        tb = self._trail_buf
        if self._trail_n < len(tb):
            tb[self._trail_n] = tool_m
            self._trail_n += 1
        else:
            tb[:-1] = tb[1:]
            tb[-1] = tool_m
        alpha = float(b[L.I_ALPHA])
        rule = int(b[L.I_RULE])
        held = bool(b[L.I_HELD])
        with self.server.atomic():
            self._tool.position = tuple(tool_m)
            self._tool.color = (250, 82, 82) if held else (255, 212, 59)
            if self._trail_n >= 2:
                self._trail.points = np.stack(
                    [tb[: self._trail_n - 1], tb[1 : self._trail_n]], axis=1
                ).astype(np.float32)
                self._trail.visible = True
            self._psm.points = psm_segments(b[L.I_Q : L.I_Q + 6]).astype(np.float32)
            if self._pred.visible:
                pred = b[L.I_PRED :].reshape(-1, 3)
                self._pred.points = to_m(pred).astype(np.float32)
            self._alpha_bar.value = max(0.0, min(100.0, 100.0 * alpha))  # type: ignore[misc]
            self._alpha_bar.color = RULE_COLOURS.get(rule, RULE_COLOURS[-1])
            rname = RULE_NAMES[rule] if 0 <= rule < 3 else "-"
            self._md_alpha.content = (
                f"alpha (robot's share): **{alpha:.2f}** &nbsp; rule set: **{rname}**"
                + (" &nbsp; **HOLD**" if held else "")
            )
            self._md_status.content = self._status_text(float(b[L.I_T]))
        self.updates += 1
