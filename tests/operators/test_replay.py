"""ReplaySource: validation of the t,x,y,z file and real-time playback against the file's t."""

from __future__ import annotations

import time

import numpy as np
import pytest

from cosurg.errors import DataError
from cosurg.operators.live import LiveInput
from cosurg.operators.replay import ReplaySource, load_replay


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def write(tmp_path, text, name="hand.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


ROWS = "t,x,y,z\n2.0,0,0,0\n2.5,10,-4,1\n3.5,10,6,1\n"


def test_playback_follows_the_file_time_and_interpolates(tmp_path):
    clock = Clock()
    src = ReplaySource(write(tmp_path, ROWS), clock=clock)
    assert src.latest() is None and not src.finished and src.duration_s == 1.5
    clock.t = 50.0
    src.open()
    src.open()  # idempotent: does not restart
    expected = {  # clock offset after open -> position (rows at file t 2.0, 2.5, 3.5)
        0.0: [0, 0, 0],
        0.25: [5, -2, 0.5],
        0.5: [10, -4, 1],
        1.0: [10, 1, 1],
        1.49: [10, 5.9, 1],
    }
    for dt, p in expected.items():
        clock.t = 50.0 + dt
        s = src.latest()
        np.testing.assert_allclose(s.position_mm, p, atol=1e-9)
        assert s.t_recv_s == clock.t and s.engaged and not s.start and not s.estop
    assert not src.finished
    clock.t = 50.0 + 1.5
    s = src.latest()
    assert src.finished and s.position_mm.tolist() == [10, 6, 1]
    assert s.t_recv_s == 51.5 and s.t_device_s == 3.5
    clock.t = 60.0  # the stream has stopped: the last sample keeps its time stamp
    assert src.latest().t_recv_s == 51.5


def test_the_end_of_a_replay_is_a_dropout(tmp_path):
    clock = Clock()
    src = ReplaySource(write(tmp_path, ROWS), clock=clock)
    dev = LiveInput(src, clock=clock)
    start = np.array([1.0, 2.0, 3.0])
    dev.reset(np.array([start, start + 1]), start, start + 1, 0.01)
    hands = []
    while clock.t < 1.52:
        hands.append(dev.read(0.0, start))
        clock.t += 0.01
    assert dev.status.reason == "ok"
    clock.t = 1.5 + 0.031
    h = dev.read(0.0, start)
    assert dev.status.held and dev.status.reason == "dropout"
    np.testing.assert_allclose(h, start + 0.2 * np.array([10.0, 6.0, 1.0]), atol=1e-9)


def test_real_time_playback_matches_the_file(tmp_path):
    t = np.arange(0.0, 0.5, 0.01)
    x = 100.0 * t
    rows = "".join(f"{a:.2f},{b:.6f},1,2\n" for a, b in zip(t, x, strict=True))
    write(tmp_path, "t,x,y,z\n" + rows)
    src = ReplaySource(tmp_path / "hand.csv")
    t0 = time.monotonic()
    src.open()
    errs = []
    while not src.finished:
        s = src.latest()
        errs.append(s.position_mm[0] - 100.0 * (s.t_recv_s - src._t_open))
        time.sleep(0.002)
    elapsed = time.monotonic() - t0
    assert np.max(np.abs(errs)) < 1e-6  # the position is the file's at the sample's time
    assert elapsed >= 0.49  # it cannot end before the file's 0.49 s
    assert src.latest().position_mm.tolist() == [49.0, 1.0, 2.0]


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", "empty file"),
        ("x,y,z,t\n0,0,0,0\n1,0,0,0\n", r"row 1 \(header\)"),
        ("t,x,y,z\n0,0,0,0\n", "1 sample row"),
        ("t,x,y,z\n0,0,0,0\n1,0,abc,0\n", r"row 3, field 'y': 'abc' is not a number"),
        ("t,x,y,z\n0,0,0,0\n1,0,0,nan\n", r"row 3, field 'z': value nan is not finite"),
        ("t,x,y,z\n0,0,0,0\n0,0,0,1\n", r"row 3, field 't': time 0.0 does not increase"),
        ("t,x,y,z\n0,0,0,0\n1,10000.5,0,0\n", r"row 3, field 'x': 10000.5 mm is beyond"),
        ("t,x,y,z\n0,0,0,0\n1,0,0\n", r"row 3: 3 fields"),
    ],
)
def test_bad_files_name_the_row_and_field(tmp_path, text, match):
    p = write(tmp_path, text)
    with pytest.raises(DataError, match=match) as exc:
        ReplaySource(p)
    assert str(p) in str(exc.value)


def test_missing_file_directory_and_byte_order_mark(tmp_path):
    with pytest.raises(DataError, match="no such replay file"):
        load_replay(tmp_path / "nope.csv")
    with pytest.raises(DataError, match="is a directory"):
        load_replay(tmp_path)
    p = tmp_path / "bom.csv"
    p.write_bytes("\ufefft,x,y,z\n0,1,2,3\n1,4,5,6\n".encode())
    t, pos = load_replay(p)
    assert t.tolist() == [0.0, 1.0] and pos.tolist() == [[1, 2, 3], [4, 5, 6]]
    p.write_bytes(b"t,x,y,z\n\xff\xfe\n")
    with pytest.raises(DataError, match="not a UTF-8"):
        load_replay(p)
