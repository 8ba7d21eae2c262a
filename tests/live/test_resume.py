"""kill -9 in the middle of a live session, then --resume: nothing half-written, nothing lost."""

from __future__ import annotations

import hashlib
import signal
import subprocess
import time

import pytest

from cosurg.study.store import StudyStore

from .conftest import COSURG, start_live

pytestmark = pytest.mark.slow


def _state(db) -> tuple[str, int, str]:
    with StudyStore.open(db) as store:
        (row,) = store.trials()
        rec = store.samples(row["id"])
        h = hashlib.sha256(b"".join(rec[k].tobytes() for k in sorted(rec))).hexdigest()
        return row["status"], store.n_sample_rows(), h


def test_kill_9_mid_trial_and_mid_questionnaire_then_resume(out_dir):
    args = ["--participant", "P04", "--out", str(out_dir), "--device", "simulated",
            "--protocol", "single", "--mode", "none", "--autostart", "--port", "0"]  # fmt: skip
    db = out_dir / "study.db"
    # 1. killed mid-trial: the trial stays pending, with no sample written.
    proc, _ = start_live([*args, "--no-questionnaire"])
    time.sleep(1.5)
    assert proc.poll() is None
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    assert _state(db)[:2] == ("pending", 0)
    # 2. resumed: the trial runs to its end; killed while waiting for the questionnaire.
    proc, _ = start_live([*args, "--resume"])
    deadline = time.monotonic() + 90
    while _state(db)[0] != "done":
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.2)
    done = _state(db)
    time.sleep(0.5)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    assert _state(db) == done and done[1] > 0
    # 3. resumed again: nothing left to run; the finished trial is intact.
    out = subprocess.run([*COSURG, "live", *args, "--resume", "--no-questionnaire"],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "0 trial(s) done" in out.stdout
    assert _state(db) == done
