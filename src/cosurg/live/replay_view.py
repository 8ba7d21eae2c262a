"""``cosurg view DB``: recorded trials (simulated or live) in the browser.

The scene is the live page's (PSM base frame, metres; :mod:`cosurg.live.viewer`): the
workspace box, the RCM, the reference path (white) and the planned path (green) of the
trial, the target, and the measured tool trace coloured either by alpha (blue 0 ->
red 1) or by the fuzzy rule set in force (the rule-set bands: green conservative,
amber moderate, red aggressive, grey none), with the hand trace faint beside it.
A timeline slider scrubs the trial: the tool marker and the PSM (drawn from the
recorded joints) follow it, and the panel shows t, alpha, the rule set and whether
the tick was held; **Play** runs it in real time.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cosurg.errors import ConfigError, StoreError
from cosurg.live.viewer import RULE_COLOURS, RULE_NAMES, box_edges, psm_segments

__all__ = ["ReplayViewer", "alpha_colours", "rule_colours", "serve_replay"]

FloatArray = NDArray[np.float64]

_STATUSES = ("done", "aborted")


def alpha_colours(alpha: FloatArray) -> NDArray[np.uint8]:
    """(T, 3) RGB of alpha in [0, 1]: blue (0, the human) -> red (1, the robot)."""
    a = np.clip(np.nan_to_num(np.asarray(alpha, dtype=np.float64)), 0.0, 1.0)[:, None]
    lo, hi = np.array([34.0, 139.0, 230.0]), np.array([250.0, 82.0, 82.0])
    return (lo + a * (hi - lo)).round().astype(np.uint8)


def rule_colours(rule: NDArray[Any]) -> NDArray[np.uint8]:
    """(T, 3) RGB of the rule set per tick (:data:`~cosurg.live.viewer.RULE_COLOURS`)."""
    table = np.array([RULE_COLOURS[i] for i in (-1, 0, 1, 2)], dtype=np.uint8)
    r = np.asarray(rule, dtype=np.int64)
    return table[np.clip(r, -1, 2) + 1]


class ReplayViewer:
    """The replay page of one study database.

    Args:
        db: a study database.
        trial: trial id to open first (default: the first recorded one).
        host: address to bind (127.0.0.1).
        port: port to ask for (the next free one is taken if it is busy).

    Raises:
        StoreError: not a study, or no recorded trial (or not the one asked for).
    """

    def __init__(
        self, db: str | Path, trial: int | None = None, host: str = "127.0.0.1", port: int = 8080
    ) -> None:
        try:
            import viser
        except ImportError:
            raise ConfigError(
                "the page needs viser: pip install 'cosurg[live]' (or make test)"
            ) from None

        from cosurg.study.store import StudyStore
        from cosurg.task.mapping import TaskFrame
        from cosurg.workspace import Workspace

        self.store = store = StudyStore.open(db)
        self.rows = {r["id"]: r for r in store.trials() if r["status"] in _STATUSES}
        if not self.rows:
            store.close()
            raise StoreError(f"{db}: no recorded trial to view (all pending)")
        if trial is not None and trial not in self.rows:
            store.close()
            raise StoreError(
                f"{db}: --trial {trial}: no recorded trial with this id; recorded: "
                f"{sorted(self.rows)[:10]}{' ...' if len(self.rows) > 10 else ''}"
            )
        self.paths = store.paths()
        cfg = store.study()["config"].get("task_config", {})
        depth = float(cfg.get("box_depth_m", 0.150))
        ws = cfg.get("workspace") or {}
        self.workspace = Workspace(lo=tuple(ws["lo"]), hi=tuple(ws["hi"])) if ws else Workspace()
        self.frame = TaskFrame.under_rcm(self.workspace, depth)
        self.server = server = viser.ViserServer(host=host, port=port, verbose=False)
        self.port = int(server.get_port())
        self.host = server.get_host()
        server.gui.configure_theme(dark_mode=True, show_logo=False, show_share_button=False)
        server.gui.main_panel.dock_right()
        c = self.frame.to_base_m(0.5 * (self.workspace.lo_mm + self.workspace.hi_mm))
        server.initial_camera.position = (c[0] + 0.10, c[1] - 0.15, c[2] + 0.10)
        server.initial_camera.look_at = (c[0], c[1], c[2] + 0.01)
        size = np.asarray(self.workspace.hi_mm - self.workspace.lo_mm) / 1000.0
        s = server.scene
        s.add_line_segments("/workspace", box_edges(c, size), (120, 160, 220), thickness=0.0006)
        s.add_icosphere("/rcm", radius=0.004, color=(255, 140, 0))
        s.add_label("/rcm/label", "RCM", position=(0.0, 0.0, 0.01))
        self._lock = threading.Lock()
        self._rec: dict[str, NDArray[Any]] = {}
        self._play = threading.Event()
        self._stop = threading.Event()
        g = server.gui
        labels = {self._label(r): i for i, r in self.rows.items()}
        self._by_label = labels
        first = trial if trial is not None else next(iter(self.rows))
        self._trial_dd = g.add_dropdown(
            "Trial", tuple(labels), initial_value=self._label(self.rows[first])
        )
        self._colour_dd = g.add_dropdown("Colour", ("alpha", "rule set"), initial_value="alpha")
        self._slider = g.add_slider("Tick", min=0, max=1, step=1, initial_value=0)
        self._play_cb = g.add_checkbox("Play", initial_value=False)
        self._md = g.add_markdown("")
        self._md_outcome = g.add_markdown("")

        @self._trial_dd.on_update
        def _(_e: Any) -> None:
            self.load(self._by_label[str(self._trial_dd.value)])

        @self._colour_dd.on_update
        def _(_e: Any) -> None:
            self._draw_trace()

        @self._slider.on_update
        def _(_e: Any) -> None:
            self._draw_tick(int(self._slider.value))

        @self._play_cb.on_update
        def _(_e: Any) -> None:
            (self._play.set if self._play_cb.value else self._play.clear)()

        self.load(first)
        self._thread = threading.Thread(target=self._player, daemon=True, name="cosurg-replay")
        self._thread.start()

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    @staticmethod
    def _label(r: dict[str, Any]) -> str:
        return f"#{r['id']} {r['participant']} task {r['task']} {r['mode']} path {r['path']}" + (
            " (aborted)" if r["status"] == "aborted" else ""
        )

    def load(self, trial_id: int) -> None:
        """Show trial ``trial_id``: its paths, trace and timeline."""
        r = self.rows[trial_id]
        rec = self.store.samples(trial_id)
        if "measured" not in rec or len(rec["measured"]) == 0:
            self._md.content = f"trial {trial_id} has no samples"
            return
        with self._lock:
            self._rec = rec
            self._row = r
        p = self.paths[int(r["path"])]
        to_m = self.frame.to_base_m
        s = self.server.scene
        with self.server.atomic():
            for name, pts, col, th in (
                ("/reference", p["reference_mm"], (230, 230, 230), 0.0012),
                ("/planned", p["planned_mm"], (64, 192, 87), 0.0008),
            ):
                q = to_m(pts)
                s.add_line_segments(
                    name, np.stack([q[:-1], q[1:]], axis=1).astype(np.float32), col, thickness=th
                )
            s.add_icosphere(
                "/target",
                radius=0.003,
                color=(250, 82, 82),
                opacity=0.6,
                position=tuple(to_m(p["reference_mm"][-1])),
            )
            hand = to_m(rec["hand"])
            s.add_line_segments(
                "/hand",
                np.stack([hand[:-1], hand[1:]], axis=1).astype(np.float32),
                (150, 150, 160),
                thickness=0.0004,
            )
            self._slider.max = max(1, len(rec["measured"]) - 1)
            self._slider.value = 0  # type: ignore[misc]
        self._draw_trace()
        self._draw_tick(0)
        out = [f"**{self._label(r)}**", f"status: {r['status']}"]
        for key, unit in (
            ("success", ""),
            ("completion_time_s", " s"),
            ("path_error_mm2", " mm²"),
            ("alpha_mean", ""),
        ):
            v = r.get(key)
            if v is not None:
                out.append(f"{key}: {v:.3g}{unit}" if isinstance(v, float) else f"{key}: {v}")
        self._md_outcome.content = "  \n".join(out)

    def _draw_trace(self) -> None:
        with self._lock:
            rec = self._rec
        if not rec:
            return
        m = self.frame.to_base_m(rec["measured"])
        if str(self._colour_dd.value) == "alpha":
            col = alpha_colours(rec["alpha"])
        else:
            col = rule_colours(rec["rule"])
        seg = np.stack([m[:-1], m[1:]], axis=1).astype(np.float32)
        cseg = np.stack([col[:-1], col[:-1]], axis=1)
        self.server.scene.add_line_segments("/trace", seg, cseg, thickness=0.0012)

    def _draw_tick(self, k: int) -> None:
        with self._lock:
            rec = self._rec
        if not rec:
            return
        k = int(np.clip(k, 0, len(rec["measured"]) - 1))
        tool = self.frame.to_base_m(rec["measured"][k])
        a = float(rec["alpha"][k])
        rule = int(rec["rule"][k])
        held = bool(rec["held"][k]) if "held" in rec else False
        with self.server.atomic():
            self.server.scene.add_icosphere(
                "/tool", radius=0.0018, color=(255, 212, 59), position=tuple(tool)
            )
            if "q" in rec:
                self.server.scene.add_line_segments(
                    "/psm",
                    psm_segments(rec["q"][k]).astype(np.float32),
                    (205, 205, 215),
                    thickness=0.0045,
                )
            self._md.content = (
                f"t = {float(rec['t'][k]):.2f} s &nbsp; alpha = **{a:.2f}** &nbsp; rule set: "
                f"**{RULE_NAMES[rule] if 0 <= rule < 3 else '-'}**"
                + (" &nbsp; HOLD" if held else "")
            )

    def _player(self) -> None:
        while not self._stop.is_set():
            if not self._play.wait(0.1):
                continue
            with self._lock:
                rec = self._rec
            if not rec:
                continue
            dt = float(rec["t"][1] - rec["t"][0]) if len(rec["t"]) > 1 else 0.01
            step = max(1, round((1 / 30) / dt))
            k = int(self._slider.value) + step
            if k >= len(rec["t"]):
                k = 0
            self._slider.value = k  # type: ignore[misc]
            self._draw_tick(k)
            time.sleep(step * dt)

    def close(self) -> None:
        self._stop.set()
        self.server.stop()
        self.store.close()


def serve_replay(
    db: str | Path, trial: int | None = None, port: int = 8080, host: str = "127.0.0.1"
) -> None:
    """Serve the replay page of ``db`` until Ctrl-C; prints the URL."""
    v = ReplayViewer(db, trial, host=host, port=port)
    print(f"cosurg view: open {v.url} in a browser (Ctrl-C ends)", flush=True)
    try:
        while True:
            time.sleep(0.5)
    finally:
        v.close()
