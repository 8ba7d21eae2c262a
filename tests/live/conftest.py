"""Fixtures of the live tests: the learned path cache (once per run) and headless Chromium."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_FLAGS = [
    "--headless=new",
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-default-apps",
    "--no-first-run",
    "--metrics-recording-only",
    "--disable-domain-reliability",
]
COSURG = [sys.executable, "-m", "cosurg.cli"]


@pytest.fixture(scope="session")
def path_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A cache folder holding the learned path 1: the LfD pipeline runs once per test run,
    shared by the xdist workers (the first one learns it under a file lock)."""
    import fcntl

    from cosurg.study.paths import learn_paths
    from cosurg.study.protocol import StudyConfig

    root = tmp_path_factory.getbasetemp().parent  # shared by all workers of this run
    cache = root / "live-lfd-cache"
    with (root / "live-lfd-cache.lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        learn_paths(StudyConfig(paths=(1,)), cache)  # from the cache when it is there
    return cache


@pytest.fixture
def out_dir(tmp_path: Path, path_cache: Path) -> Path:
    """A session output folder whose cache already holds path 1."""
    out = tmp_path / "live"
    shutil.copytree(path_cache, out / "cache")
    return out


@pytest.fixture(scope="session")
def browser():
    """Headless Debian Chromium through playwright; a skip says why on its own line."""
    reason = None
    if not os.path.exists(CHROMIUM):
        reason = f"{CHROMIUM} is missing (make test apt-installs chromium)"
    else:
        try:
            from playwright.sync_api import sync_playwright
        except ImportError:
            reason = "playwright is not installed (pip install -e '.[dev]')"
    if reason is not None:
        sys.stderr.write(f"\nSKIPPED browser test: {reason}\n")
        pytest.skip(reason)
    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
        try:
            yield b
        finally:
            b.close()


def start_live(
    args: list[str], env_extra: dict[str, str] | None = None
) -> tuple[subprocess.Popen, str]:
    """Start ``cosurg live ARGS``; return the process and the page's URL it printed."""
    env = dict(os.environ, PYTHONUNBUFFERED="1", **(env_extra or {}))
    proc = subprocess.Popen(
        [*COSURG, "live", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )
    deadline = time.monotonic() + 120
    assert proc.stdout is not None
    lines = []
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        m = re.search(r"open (http://127\.0\.0\.1:\d+)", line)
        if m:
            return proc, m.group(1)
    proc.kill()
    raise AssertionError("cosurg live printed no URL:\n" + "".join(lines))


def pixel_variance(png: bytes, box: tuple[int, int, int, int] | None = None) -> float:
    """Variance of the grey levels of a PNG (optionally of a crop box)."""
    import io

    import numpy as np
    from PIL import Image

    im = Image.open(io.BytesIO(png)).convert("L")
    if box is not None:
        im = im.crop(box)
    return float(np.asarray(im, dtype=np.float64).var())
