"""The page in a real headless Chromium (Debian's, through playwright): scene, UDP, questionnaire.

Loopback only: the viewer and the UDP device bind 127.0.0.1, the sender sends to it.
"""

from __future__ import annotations

import io
import os
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from cosurg.study.store import StudyStore

from .conftest import pixel_variance, start_live

pytestmark = [pytest.mark.slow, pytest.mark.realtime]

SCENE = (0, 0, 940, 720)  # the 3-D view, left of the panel, at 1280 x 720


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _listeners(proto: str, port: int) -> set[str]:
    """Local addresses bound to ``port`` (/proc/net/tcp: LISTEN only; udp: all)."""
    out = set()
    for line in Path(f"/proc/net/{proto}").read_text().splitlines()[1:]:
        f = line.split()
        addr, p = f[1].split(":")
        if int(p, 16) != port or (proto == "tcp" and f[3] != "0A"):
            continue
        out.add(socket.inet_ntoa(bytes.fromhex(addr)[::-1]))
    return out


@pytest.fixture
def pages(browser):
    """Opens pages in a fresh context, closed after the test: a page left open keeps
    rendering WebGL in software (and reconnecting) and starves the next test's page."""
    context = browser.new_context(viewport={"width": 1280, "height": 720})
    yield lambda url: _open(context, url)
    context.close()


def _open(context, url: str):
    page = context.new_page()
    page.goto(url)
    page.wait_for_selector("canvas", timeout=180_000)
    page.get_by_text("cosurg").first.wait_for(timeout=180_000)
    close = page.locator(".mantine-Notification-closeButton")  # viser's software-WebGL notice
    try:
        close.first.click(timeout=10_000, force=True)
    except Exception:  # no notice on this machine
        pass
    return page


def _shot(page) -> bytes:
    return page.screenshot(timeout=120_000)


def _changed_pixels(a: bytes, b: bytes) -> int:
    """Pixels of the 3-D view whose grey level changed by more than 25 of 255."""
    from PIL import Image

    ia = np.asarray(Image.open(io.BytesIO(a)).convert("L").crop(SCENE), dtype=np.float64)
    ib = np.asarray(Image.open(io.BytesIO(b)).convert("L").crop(SCENE), dtype=np.float64)
    return int(np.count_nonzero(np.abs(ia - ib) > 25.0))


def _exit(proc, timeout: float = 60) -> tuple[int, str]:
    """Wait for ``proc``; its exit code and the rest of its output."""
    out, _ = proc.communicate(timeout=timeout)
    return proc.returncode, out


def store_stats(out_dir: Path, trial_id: int) -> object:
    with StudyStore.open(out_dir / "study.db") as store:
        return store.live_stats(trial_id)


def _wait(pred, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def test_udp_hand_line_moves_the_tool_in_the_page_and_in_the_db(pages, out_dir):
    from cosurg.operators.udp import UDPSender

    vport, uport = _free_port(socket.SOCK_STREAM), _free_port(socket.SOCK_DGRAM)
    proc, url = start_live([
        "--participant", "P01", "--out", str(out_dir), "--device", "udp", "--protocol",
        "single", "--mode", "none", "--no-questionnaire",
        "--udp-port", str(uport), "--port", str(vport),
    ])  # fmt: skip
    sender = UDPSender(port=uport)
    state = {"x": 0.0, "start": False, "estop": False, "run": True}

    def stream() -> None:  # 200 Hz, the handle at (x, 0, 0) mm in the device frame
        try:  # a steady stream on a loaded machine (a 30 ms gap is a dropout)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(5))
        except (AttributeError, OSError):
            pass
        while state["run"]:
            sender.send((state["x"], 0.0, 0.0), start=state["start"], estop=state["estop"])
            time.sleep(0.005)

    th = threading.Thread(target=stream, daemon=True)
    try:
        # Binding: the page and the device listen on the loopback address only.
        assert _listeners("tcp", int(url.rsplit(":", 1)[1])) == {"127.0.0.1"}
        _wait(lambda: _listeners("udp", uport) == {"127.0.0.1"}, 30, "the udp socket")
        page = pages(url)
        th.start()  # valid samples, but no trial before the device's start button
        page.get_by_text("Follow the white path").wait_for(timeout=120_000)
        time.sleep(2.0)
        before = _shot(page)
        assert pixel_variance(before, SCENE) > 20.0  # a scene, not a blank canvas
        state["start"] = True  # the device's start bit starts the trial
        page.get_by_text("Trial 1 of 1 is running").wait_for(timeout=120_000)
        state["start"] = False
        t0 = time.monotonic()
        while (s := time.monotonic() - t0) < 2.0:  # a straight 100 mm line along x
            state["x"] = 50.0 * s
            time.sleep(0.005)
        state["x"] = 100.0
        time.sleep(1.0)
        after = _shot(page)  # the trial runs until the e-stop: the README's picture
        keep = os.environ.get("COSURG_SCREENSHOT")
        if keep:
            Path(keep).write_bytes(after)
        # The tool (20 mm), its trail and the PSM moved: many pixels changed.
        assert _changed_pixels(before, after) > 300
        state["estop"] = True  # the device's e-stop bit ends the trial (aborted, kept)
        code, out = _exit(proc)
        assert code == 0, out
    finally:
        state["run"] = False
        sender.close()
        if proc.poll() is None:
            proc.kill()
    with StudyStore.open(out_dir / "study.db") as store:
        (row,) = store.trials()
        rec = store.samples(row["id"])
    # Aborted by the e-stop bit, or done at the time limit if the screenshots were slow.
    assert row["status"] in ("aborted", "done")
    m = rec["measured"][~rec["held"]]
    assert len(m) > 10, (row["status"], len(rec["t"]), store_stats(out_dir, row["id"]))
    # Motion scale 0.2: 100 mm of handle -> 20 mm of tool along +x, straight.
    assert m[:, 0].max() - m[:, 0].min() == pytest.approx(20.0, abs=0.5)
    assert np.ptp(m[:, 1]) < 0.05 and np.ptp(m[:, 2]) < 0.05
    assert np.all(np.diff(m[:, 0]) > -1e-6)


def test_questionnaire_submitted_by_clicking_lands_in_the_db(pages, out_dir):
    vport = _free_port(socket.SOCK_STREAM)
    proc, url = start_live([
        "--participant", "P03", "--out", str(out_dir), "--device", "simulated",
        "--protocol", "single", "--mode", "auto", "--port", str(vport),
    ])  # fmt: skip
    try:
        page = pages(url)
        page.get_by_text("Follow the white path").wait_for(timeout=120_000)
        page.get_by_role("button", name="Start").click(force=True)
        page.get_by_role("button", name="Submit answers").wait_for(timeout=120_000)
        # Incomplete: refused in the page, nothing stored.
        page.get_by_role("button", name="Submit answers").click(force=True)
        page.get_by_text("Not submitted").wait_for(timeout=30_000)
        with StudyStore.open(out_dir / "study.db") as store:
            assert store.answers() == []
        # On this VM the server sometimes misses a dropdown's change that the page shows
        # (then the page says "Not submitted" again): the participant answers once more.
        for attempt in range(3):
            for label, score in (("I could reach the target in one go (auto)", "4 agree"),
                                 ("I could follow the path (auto)", "2 disagree")):  # fmt: skip
                for choice in (["3 neutral"] if attempt else []) + [score]:  # a change
                    page.get_by_label(label).click(force=True)
                    page.get_by_role("option", name=choice).click(force=True)
                page.get_by_label(label).and_(page.locator(f'[value="{score}"]')).wait_for(
                    timeout=30_000
                )
            time.sleep(0.5)
            page.get_by_role("button", name="Submit answers").click(force=True)
            try:
                page.get_by_text("Thank you").first.wait_for(timeout=15_000)
                break
            except Exception:
                if attempt == 2:
                    raise
                print(f"\nquestionnaire: submission {attempt + 1} not registered; answering again")
        code, out = _exit(proc)
        assert code == 0, out
    finally:
        if proc.poll() is None:
            proc.kill()
    with StudyStore.open(out_dir / "study.db") as store:
        got = {(a.participant, a.mode, a.after_trials, a.statement, a.score)
               for a in store.answers()}  # fmt: skip
    assert got == {("P03", "auto", 1, "efficiency", 4), ("P03", "auto", 1, "performance", 2)}
    assert (out_dir / "report.html").exists()


def _gizmo_arrow(png: bytes) -> tuple[np.ndarray, np.ndarray]:
    """Screen points (x, y) [px] of the gizmo's red (x) arrow: a point to grab near its
    tip, and the unit direction from its base to its tip. The arrow is the most elongated
    red-dominant blob of the 3-D view (the plane handle beside it is square)."""
    from PIL import Image
    from scipy import ndimage

    im = np.asarray(Image.open(io.BytesIO(png)).convert("RGB").crop(SCENE), dtype=np.float64)
    r, g, b = im[..., 0], im[..., 1], im[..., 2]
    lab, n = ndimage.label((r > 40) & (r > 1.8 * g) & (r > 1.3 * b))
    best, arrow = 0.0, None
    for k in range(1, n + 1):
        ys, xs = np.nonzero(lab == k)
        if xs.size < 30:
            continue
        pts = np.column_stack([xs, ys]).astype(np.float64)
        cov = np.cov((pts - pts.mean(0)).T)
        ev, evec = np.linalg.eigh(cov)
        elongation = float(np.sqrt(ev[1] / max(ev[0], 1e-9)))
        if elongation > best:
            best, arrow = elongation, (k, pts, evec[:, 1])
    assert arrow is not None and best > 2.5, f"no gizmo arrow in the view (elongation {best})"
    k, pts, axis = arrow
    proj = (pts - pts.mean(0)) @ axis
    lo, hi = pts[np.argmin(proj)], pts[np.argmax(proj)]
    ys, xs = np.nonzero((lab > 0) & (lab != k))
    assert xs.size > 0, "no gizmo plane handle beside the arrow"
    others = np.array([xs.mean(), ys.mean()])
    # the tip is the end farther from the gizmo's centre (where the plane handle is)
    tip, base = (hi, lo) if np.linalg.norm(hi - others) > np.linalg.norm(lo - others) else (lo, hi)
    grab = base + 0.7 * (tip - base)
    return grab, (tip - base) / np.linalg.norm(tip - base)


def test_the_page_starts_a_trial_the_gizmo_drives_it_and_the_estop_ends_it(pages, out_dir):
    vport = _free_port(socket.SOCK_STREAM)
    proc, url = start_live([
        "--participant", "P06", "--out", str(out_dir), "--device", "browser", "--protocol",
        "single", "--mode", "none", "--no-questionnaire", "--port", str(vport),
    ])  # fmt: skip
    try:
        page = pages(url)
        page.get_by_text("Follow the white path").wait_for(timeout=120_000)
        time.sleep(2.0)
        grab, direction = _gizmo_arrow(_shot(page))
        page.get_by_role("button", name="Start").click(force=True)
        page.get_by_text("Trial 1 of 1 is running").wait_for(timeout=120_000)
        x0, y0 = float(grab[0]), float(grab[1])
        page.mouse.move(x0, y0)
        page.mouse.down()
        for k in range(1, 21):  # 80 px along the arrow, over about a second
            d = 4.0 * k * direction
            page.mouse.move(x0 + float(d[0]), y0 + float(d[1]))
            time.sleep(0.05)
        page.mouse.up()
        time.sleep(1.0)
        page.get_by_role("button", name="E-STOP").click(force=True)
        code, out = _exit(proc)
        assert code == 0, out
    finally:
        if proc.poll() is None:
            proc.kill()
    with StudyStore.open(out_dir / "study.db") as store:
        (row,) = store.trials()
        stats = store.live_stats(row["id"])
        rec = store.samples(row["id"])
    assert row["status"] == "aborted" and stats["abort_reason"] == "page"
    assert stats["device"] == "browser" and len(rec["t"]) > 10
    # The dragged arrow moved the tool along one axis of the scene, by millimetres.
    move = rec["measured"][-1] - rec["measured"][0]
    assert np.linalg.norm(move) > 2.0, move
    assert np.abs(move).max() > 0.95 * np.linalg.norm(move), move
    # viser sends the gizmo at ~10-20 Hz; interpolated, the hand (before the controller's
    # rate limit) moves in many small steps at 100 Hz, not one jump per event.
    hand = rec["hand"]
    steps = np.linalg.norm(np.diff(hand, axis=0), axis=1)
    assert steps.max() < 0.1 * np.linalg.norm(hand[-1] - hand[0]), steps.max()
