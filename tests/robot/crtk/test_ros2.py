"""The round trip over ROS 2 (PyPI rclpy), confined to a network namespace with only loopback."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

pytestmark = pytest.mark.realtime

ROOT = Path(__file__).resolve().parents[3]
ROS2_PYTHON = Path(os.environ.get("COSURG_ROS2_PYTHON", ROOT / ".venv" / "ros2" / "bin" / "python"))
SCRIPT = Path(__file__).with_name("_ros2_roundtrip.py")


def _confined() -> str | None:
    """Why a network namespace cannot be made here, or None when it can."""
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return "unshare or ip (util-linux, iproute2) not installed"
    res = subprocess.run(
        ["unshare", "-n", "sh", "-c", "ip link set lo up && ip -o link"],
        capture_output=True,
        text=True,
    )
    if res.returncode != 0:
        return f"cannot make a network namespace: {res.stderr.strip()}"
    if "lo" not in res.stdout or any(w in res.stdout for w in ("eth", "ens", "wlan")):
        return f"unexpected interfaces in the namespace: {res.stdout!r}"
    return None


@pytest.mark.slow
def test_round_trip_over_ros2_confined():
    why = _confined()
    if why is not None:
        print(f"\nSKIP ROS 2 round trip: {why}")
        pytest.skip(why)
    if not ROS2_PYTHON.exists():
        why = f"no ROS 2 environment at {ROS2_PYTHON}: run 'make ros'"
        print(f"\nSKIP ROS 2 round trip: {why}")
        pytest.skip(why)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("ROS_", "_ROS_WHEELS"))}
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(os.getpid() % 100)
    cmd = ["unshare", "-n", "sh", "-c", f'ip link set lo up && exec "{ROS2_PYTHON}" "{SCRIPT}"']
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=240)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-4000:]
    out = json.loads(res.stdout.strip().splitlines()[-1])
    print(
        f"\nROS 2: check_robot passed; servo_cp path within {out['gap_m'] * 1e3:.3f} mm of the "
        f"in-process PSM; holds {out['holds']}, rejected {out['rejected']}"
    )
    assert out["check_robot"]
    assert out["end_gap_m"] < 1e-6  # the same pose at the end
    if out["holds"] == 0:
        # The arm followed the same path, at most one period behind when a reply was late.
        assert out["gap_m"] <= out["step_m"] + 1e-4
    else:  # a late arm made the client hold (30 ms rule): it lags, by design
        print(f"ROS 2: {out['holds']} holds (machine load): path gap not compared")
