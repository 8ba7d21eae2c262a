"""The dVRK's own crtk_python_client against ``serve-crtk --ros 1``, when a checkout is given.

Its code cannot be fetched in CI, so the test runs only with ``CRTK_PYTHON_CLIENT`` set to
a checkout of collaborative-robotics/crtk_python_client (README: "The real dVRK").
"""

from __future__ import annotations

import ast
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).parent
SCRIPT = HERE / "stock_client_drive.py"
README = HERE.parents[2] / "README.md"


def test_readme_shows_the_script_that_is_run():
    assert SCRIPT.read_text().strip() in README.read_text()


@pytest.mark.realtime
def test_stock_crtk_python_client_drives_the_served_arm(serve):
    checkout = os.environ.get("CRTK_PYTHON_CLIENT")
    if not checkout or not (Path(checkout) / "src" / "crtk" / "utils.py").is_file():
        why = f"CRTK_PYTHON_CLIENT={checkout!r} is not a crtk_python_client checkout (src/crtk)"
        print(f"\nSKIP stock CRTK client: {why}")
        pytest.skip(why)
    srv = serve()
    env = {**os.environ, "ROS_VERSION": "1", "PYTHONPATH": str(Path(checkout) / "src")}
    res = subprocess.run(
        [sys.executable, str(SCRIPT), srv.namespace],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stdout + res.stderr[-3000:] + srv.stop()
    print("\n" + res.stdout)
    out = dict(
        re.findall(
            r"^(homed at|servo_cp moved x by|move_jp reached|move_cp back "
            r"within) (.*)$",
            res.stdout,
            flags=re.M,
        )
    )
    assert float(out["servo_cp moved x by"]) == pytest.approx(0.005, abs=1e-6)
    np.testing.assert_allclose(
        ast.literal_eval(out["move_jp reached"]), [0.2, -0.1, 0.12, 0.1, 0.0, 0.0], atol=1e-9
    )
    assert float(out["move_cp back within"]) < 1e-6
