"""The live loop's timing with the page open in a headless browser (issue #7 §6).

60 s at 100 Hz and 10 s at 1 kHz, kinematic backend, mode auto on bundled path 1 (its
reference as the planned path), a synthetic hand circling in the workspace (the target
radius is made tiny so that no run ends early), the viser page connected in Debian's
headless Chromium through playwright. Prints the period error p50 / p99 / max and the
missed deadlines (see ``cosurg.live.loop``), the page's update count and the scheduling
policy the loop got (``fifo`` where the OS allows real-time priority).

    .venv/bin/python benchmarks/bench_live.py [--short]
"""

from __future__ import annotations

import gc
import math
import sys
import time

import numpy as np

from cosurg.demos import load_bundled
from cosurg.live.loop import LiveSlot, run_live_trial
from cosurg.live.session import _SWITCH_INTERVAL_S, _realtime
from cosurg.live.viewer import TrialScene
from cosurg.live.viewer_process import ViewerProcess
from cosurg.task.config import TaskConfig
from cosurg.task.trajectory_follow import TrajectoryFollowTask

FLAGS = ["--headless=new", "--no-sandbox", "--use-angle=swiftshader",
         "--enable-unsafe-swiftshader", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--no-first-run"]  # fmt: skip


class Circle:
    """A hand circling 20 mm around the box centre at 0.2 Hz (a new array per read)."""

    def __init__(self, centre: np.ndarray) -> None:
        self.c = centre

    def read(self, t_s: float, tool_mm: np.ndarray) -> np.ndarray:
        w = 2 * math.pi * 0.2 * t_s
        return self.c + np.array([20.0 * math.cos(w), 20.0 * math.sin(w), 0.0])


def run(rate_hz: float, seconds: float, page_url_cb) -> None:
    ref = np.asarray(load_bundled(1).positions, dtype=np.float64)
    cfg = TaskConfig(period_s=1.0 / rate_hz, time_limit_s=seconds, target_radius_mm=1e-9)
    task = TrajectoryFollowTask(ref, ref, "auto", False, cfg)
    slot = LiveSlot(cfg.shared.horizon, shared=True)
    viewer = ViewerProcess(cfg.task_frame(), cfg.workspace, slot, port=8765)
    viewer.show_trial(TrialScene(ref, ref, ref[0], ref[-1], 1.0))
    page = page_url_cb(viewer.url)
    time.sleep(3.0)  # the page loads and connects
    dev = Circle(np.array([50.0, 50.0, 35.0]))
    task.reset(0, task.start_mm)
    for _ in range(3):
        task.tick(task.start_mm)
    task.reset(0, task.start_mm)
    old = sys.getswitchinterval()
    sys.setswitchinterval(_SWITCH_INTERVAL_S)
    gc.collect()
    gc.disable()
    sched = _realtime(True)
    try:
        res = run_live_trial(task, dev, slot=slot)
    finally:
        _realtime(False)
        gc.enable()
        sys.setswitchinterval(old)
    s = res.stats
    print(
        f"{rate_hz:6.0f} Hz {seconds:4.0f} s: ticks {s.n_ticks}, period error p50 "
        f"{s.p50_s * 1e6:7.1f} us, p99 {s.p99_s * 1e6:7.1f} us, max {s.max_s * 1e3:6.2f} ms, "
        f"missed {s.missed} ({100 * s.missed / max(1, s.n_ticks):.2f} %); page updates "
        f"{viewer.updates} ({viewer.updates / seconds:.1f}/s), clients {viewer.clients}, "
        f"scheduler {sched}",
        flush=True,
    )
    page.close()
    viewer.close()
    task.close()


def main() -> None:
    from playwright.sync_api import sync_playwright

    short = "--short" in sys.argv
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path="/usr/bin/chromium", args=FLAGS)

        def open_page(url: str):
            page = browser.new_page(viewport={"width": 1280, "height": 720})
            page.goto(url)
            return page

        run(100.0, 10.0 if short else 60.0, open_page)
        run(1000.0, 3.0 if short else 10.0, open_page)
        browser.close()


if __name__ == "__main__":
    main()
