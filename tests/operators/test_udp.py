"""UDPSource over real loopback sockets: datagram checks, sequence numbers, floods, binding.

Every datagram goes through a real 127.0.0.1 UDP socket to a real receiver thread. The
expected verdicts are computed by an oracle written here independently of the source
(byte slicing and ``int.from_bytes``, not the module's ``struct`` format).
"""

from __future__ import annotations

import math
import socket
import struct
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cosurg.errors import DeviceError
from cosurg.operators.live import check_device_source
from cosurg.operators.udp import (
    REJECTIONS,
    UDPSender,
    UDPSource,
    classify,
    pack_sample,
    seq_newer,
)

# -- an independent oracle ----------------------------------------------------------------


def oracle_fields(d: bytes) -> str:
    """Verdict from the issue's table, byte by byte."""
    if len(d) != 42:
        return "bad_size"
    if d[0:4] != b"CSRG":
        return "bad_magic"
    if d[4] != 1:
        return "bad_version"
    if d[5] & 0b1111_1000:
        return "bad_flags"
    xyz = [struct.unpack("<d", d[18 + 8 * i : 26 + 8 * i])[0] for i in range(3)]
    if any(math.isnan(v) or math.isinf(v) for v in xyz):
        return "non_finite"
    if any(v > 10_000.0 or v < -10_000.0 for v in xyz):
        return "out_of_range"
    return "ok"


def oracle_seq(d: bytes) -> int:
    return int.from_bytes(d[6:10], "little")


def signed_diff(a: int, b: int) -> int:
    """a - b as a signed 32-bit number."""
    return ((a - b + 2**31) % 2**32) - 2**31


def oracle_stream(datagrams: list[bytes]) -> tuple[dict[str, int], bytes | None]:
    """Expected counters of a burst read once at its end, and the datagram latest() gives."""
    counts = dict.fromkeys(("received", "accepted", *REJECTIONS), 0)
    last: int | None = None
    newest: bytes | None = None
    n_valid = 0
    for d in datagrams:
        counts["received"] += 1
        v = oracle_fields(d)
        if v != "ok":
            counts[v] += 1
            continue
        s = oracle_seq(d)
        if last is not None and signed_diff(s, last) <= 0:
            counts["stale_seq"] += 1
            continue
        last, newest = s, d
        n_valid += 1
    counts["accepted"] = 1 if n_valid else 0
    counts["flood_dropped"] = max(n_valid - 1, 0)
    return counts, newest


# -- helpers ------------------------------------------------------------------------------


def wait_received(src: UDPSource, n: int, timeout_s: float = 5.0) -> dict[str, int]:
    deadline = time.monotonic() + timeout_s
    c = src.counters()
    while c["received"] < n and time.monotonic() < deadline:
        time.sleep(0.001)
        c = src.counters()
    return c


@pytest.fixture
def source():
    src = UDPSource(port=0)
    src.open()
    yield src
    src.close()


def burst(src: UDPSource, datagrams: list[bytes]) -> dict[str, int]:
    before = src.counters()["received"]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        for d in datagrams:
            tx.sendto(d, ("127.0.0.1", src.port))
    return wait_received(src, before + len(datagrams))


def sample_matches(s, d: bytes) -> bool:
    xyz = [struct.unpack("<d", d[18 + 8 * i : 26 + 8 * i])[0] for i in range(3)]
    return (
        s.seq == oracle_seq(d)
        and s.position_mm.tolist() == xyz
        and s.engaged == bool(d[5] & 1)
        and s.start == bool(d[5] & 2)
        and s.estop == bool(d[5] & 4)
    )


# -- pure parts ---------------------------------------------------------------------------


def test_pack_sample_is_the_issue_layout():
    d = pack_sample(
        [1.5, -2.0, 3.25], 0x01020304, t_device_s=7.5, engaged=True, start=False, estop=True
    )
    assert len(d) == 42
    assert d[:4] == b"CSRG" and d[4] == 1 and d[5] == 0b101
    assert d[6:10] == bytes([4, 3, 2, 1])
    assert struct.unpack("<4d", d[10:]) == (7.5, 1.5, -2.0, 3.25)


@given(st.integers(0, 2**32 - 1), st.integers(0, 2**32 - 1))
def test_seq_newer_is_serial_number_arithmetic(a, b):
    assert seq_newer(a, b) == (signed_diff(a, b) > 0)
    if a != b and (a - b) % 2**32 != 2**31:
        assert seq_newer(a, b) != seq_newer(b, a)


def test_seq_wraps_around():
    assert seq_newer(0, 2**32 - 1) and seq_newer(5, 2**32 - 3)
    assert not seq_newer(2**32 - 1, 0) and not seq_newer(7, 7)


@given(st.binary(min_size=0, max_size=64))
def test_classify_matches_the_oracle_on_random_bytes(d):
    assert classify(d) == oracle_fields(d)


# -- every wrong field, through the socket ------------------------------------------------

GOOD = [1.0, 2.0, 3.0]


def wrong_field_datagrams() -> list[tuple[str, bytes]]:
    ok = pack_sample(GOOD, 100)
    return [
        ("bad_size", b""),
        ("bad_size", ok[:41]),
        ("bad_size", ok + b"\x00"),
        ("bad_size", ok * 2),
        ("bad_magic", pack_sample(GOOD, 101, magic=b"CSRX")),
        ("bad_magic", pack_sample(GOOD, 102, magic=b"csrg")),
        ("bad_version", pack_sample(GOOD, 103, version=0)),
        ("bad_version", pack_sample(GOOD, 104, version=2)),
        ("bad_flags", pack_sample(GOOD, 105, flags=0x08)),
        ("bad_flags", pack_sample(GOOD, 106, flags=0xFF)),
        ("non_finite", pack_sample([math.nan, 0.0, 0.0], 107)),
        ("non_finite", pack_sample([0.0, math.inf, 0.0], 108)),
        ("non_finite", pack_sample([0.0, 0.0, -math.inf], 109)),
        ("out_of_range", pack_sample([10_000.001, 0.0, 0.0], 110)),
        ("out_of_range", pack_sample([0.0, -1e300, 0.0], 111)),
        ("out_of_range", pack_sample([0.0, 0.0, 20_000.0], 112)),
    ]


def test_every_wrong_field_is_rejected_and_counted(source):
    cases = wrong_field_datagrams()
    c = burst(source, [d for _, d in cases])
    assert source.latest() is None  # nothing valid was sent
    expected = dict.fromkeys(("received", "accepted", *REJECTIONS), 0)
    expected["received"] = len(cases)
    for reason, _ in cases:
        expected[reason] += 1
    assert {k: c[k] for k in expected} == expected
    # the edge of the range is accepted, then a valid sample follows
    c = burst(source, [pack_sample([10_000.0, -10_000.0, 0.0], 1)])
    s = source.latest()
    assert s is not None and s.position_mm.tolist() == [10_000.0, -10_000.0, 0.0]
    assert c["accepted"] == 1


def test_device_time_may_be_nan(source):
    burst(source, [pack_sample(GOOD, 1, t_device_s=math.nan)])
    s = source.latest()
    assert s is not None and math.isnan(s.t_device_s) and s.position_mm.tolist() == GOOD


# -- sequence numbers -----------------------------------------------------------------------


def test_duplicated_replayed_and_reordered_sequence_numbers(source):
    seqs = [10, 11, 11, 9, 12, 12, 5, 13, 11, 14]
    dgs = [pack_sample([float(s), 0.0, 0.0], s) for s in seqs]
    expected, newest = oracle_stream(dgs)
    c = burst(source, dgs)
    assert expected["stale_seq"] == 5
    assert {k: c[k] for k in expected} == expected
    assert sample_matches(source.latest(), newest)
    assert source.latest().seq == 14


def test_sequence_numbers_wrap_around(source):
    seqs = [2**32 - 3, 2**32 - 2, 2**32 - 1, 0, 1, 2**32 - 1, 2]
    dgs = [pack_sample([float(i), 0.0, 0.0], s) for i, s in enumerate(seqs)]
    got = []
    with UDPSender(port=source.port) as tx:
        for i, d in enumerate(dgs):
            tx.send_raw(d)
            wait_received(source, i + 1)
            got.append(source.latest().seq)
    assert got == [2**32 - 3, 2**32 - 2, 2**32 - 1, 0, 1, 1, 2]  # the late 2**32-1 is stale
    c = source.counters()
    assert c["stale_seq"] == 1 and c["accepted"] == 6 and c["flood_dropped"] == 0


def test_a_restarted_sender_is_accepted_after_the_resync_silence():
    src = UDPSource(port=0, resync_after_s=0.2)
    src.open()
    try:
        with UDPSender(port=src.port, seq=1000) as tx:
            tx.send(GOOD)
            wait_received(src, 1)
        with UDPSender(port=src.port, seq=0) as tx:
            tx.send(GOOD)  # 0 is older than 1000: stale within the resync window
            wait_received(src, 2)
            assert src.counters()["stale_seq"] == 1 and src.latest().seq == 1000
            time.sleep(0.3)
            tx.send(GOOD)
            c = wait_received(src, 3)
        assert src.latest().seq == 1 and c["resyncs"] == 1 and c["stale_seq"] == 1
    finally:
        src.close()


# -- floods ----------------------------------------------------------------------------------


def test_a_flood_keeps_the_newest_and_counts_the_rest(source):
    n = 250  # within the socket buffer, so the kernel drops none
    with UDPSender(port=source.port) as tx:
        for i in range(n):
            tx.send([float(i), 0.0, 0.0])
    c = wait_received(source, n)
    s = source.latest()
    assert s.seq == n - 1 and s.position_mm[0] == n - 1
    assert c["received"] == n and c["accepted"] == 1 and c["flood_dropped"] == n - 1


def test_samples_the_loop_reads_are_not_counted_as_flood(source):
    with UDPSender(port=source.port) as tx:
        for i in range(50):
            tx.send([float(i), 0.0, 0.0])
            wait_received(source, i + 1)
            assert source.latest().seq == i
    c = source.counters()
    assert c["accepted"] == 50 and c["flood_dropped"] == 0


# -- fuzzing -------------------------------------------------------------------------------

valid_datagram = st.builds(
    lambda xyz, seq, flags, t: pack_sample(xyz, seq, flags=flags, t_device_s=t),
    st.lists(st.floats(-10_000.0, 10_000.0), min_size=3, max_size=3),
    st.sampled_from([0, 1, 2, 5, 999, 2**31, 2**32 - 1]),
    st.integers(0, 7),
    st.floats(allow_nan=True, allow_infinity=True),
)


def mutated(d: bytes, pos: int, byte: int) -> bytes:
    return d[: pos % 42] + bytes([byte]) + d[pos % 42 + 1 :]


datagram = st.one_of(
    st.binary(min_size=0, max_size=80),
    st.binary(min_size=42, max_size=42),
    valid_datagram,
    st.builds(mutated, valid_datagram, st.integers(0, 41), st.integers(0, 255)),
    st.builds(
        lambda d, b: b"CSRG\x01" + b[:37], valid_datagram, st.binary(min_size=37, max_size=37)
    ),
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(datagram, min_size=1, max_size=120))
def test_fuzzed_bursts_counters_match_and_only_valid_samples_come_out(dgs):
    src = UDPSource(port=0)
    src.open()
    try:
        expected, newest = oracle_stream(dgs)
        c = burst(src, dgs)
        assert c == {**expected, "resyncs": 0, "kernel_dropped": 0}
        s = src.latest()
        if newest is None:
            assert s is None
        else:
            assert sample_matches(s, newest)
            assert np.all(np.isfinite(s.position_mm))
            assert np.all(np.abs(s.position_mm) <= 10_000.0)
    finally:
        src.close()


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(datagram, min_size=1, max_size=120), st.randoms(use_true_random=False))
def test_fuzzed_stream_read_while_it_arrives_never_returns_a_bad_sample(dgs, rnd):
    """The loop reads while datagrams arrive: every sample it gets is one valid one sent."""
    src = UDPSource(port=0)
    src.open()
    try:
        expected, _ = oracle_stream(dgs)
        valid: dict[int, list[bytes]] = {}  # seq -> the valid datagrams with it (in stream
        last = None  # order, by the oracle); wrap-around can make a seq valid twice
        n_valid = 0
        for d in dgs:
            if oracle_fields(d) == "ok" and (last is None or signed_diff(oracle_seq(d), last) > 0):
                last = oracle_seq(d)
                valid.setdefault(last, []).append(d)
                n_valid += 1
        seen = []
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for d in dgs:
                tx.sendto(d, ("127.0.0.1", src.port))
                if rnd.random() < 0.3:
                    time.sleep(0.0002)
                s = src.latest()
                if s is not None:
                    seen.append(s)
        c = wait_received(src, len(dgs))
        seen.append(src.latest())
        for s in seen:
            if s is not None:
                assert any(sample_matches(s, d) for d in valid.get(s.seq, []))
        for k in ("received", *REJECTIONS[:-1]):
            assert c[k] == expected[k], k
        assert c["accepted"] + c["flood_dropped"] == n_valid
        assert c["accepted"] >= len({id(s) for s in seen if s is not None})
    finally:
        src.close()


# -- binding -------------------------------------------------------------------------------


def _proc_net_udp_ports() -> dict[int, str]:
    out = {}
    with open("/proc/net/udp") as fh:
        next(fh)
        for line in fh:
            local = line.split()[1]
            ip_hex, port_hex = local.split(":")
            ip = socket.inet_ntoa(bytes.fromhex(ip_hex)[::-1])
            out[int(port_hex, 16)] = ip
    return out


def test_binds_loopback_only_and_reads_back_its_port(source):
    assert source.address == ("127.0.0.1", source.port)
    assert source.port != 0
    assert _proc_net_udp_ports()[source.port] == "127.0.0.1"


def test_the_default_port_is_9870_on_loopback():
    src = UDPSource()
    try:
        src.open()
    except DeviceError as exc:  # something else holds 9870 on this machine
        why = f"port 9870 is taken here: {exc}"
        print(f"\nSKIP default UDP port: {why}")
        pytest.skip(why)
    try:
        assert src.address == ("127.0.0.1", 9870)
        assert _proc_net_udp_ports()[9870] == "127.0.0.1"
    finally:
        src.close()


def test_a_taken_port_is_a_device_error(source):
    other = UDPSource(port=source.port)
    with pytest.raises(DeviceError, match=rf"127\.0\.0\.1:{source.port}"):
        other.open()


def test_open_and_close_are_idempotent_and_close_releases_the_port():
    src = UDPSource(port=0)
    src.open()
    port = src.port
    src.open()
    assert src.port == port
    src.close()
    src.close()
    assert port not in _proc_net_udp_ports()
    again = UDPSource(port=port)
    again.open()  # the port is free again
    again.close()


def test_udp_source_conforms():
    src = UDPSource(port=0)
    src.open()
    with UDPSender(port=src.port) as tx:
        tx.send(GOOD)
        wait_received(src, 1)
        check_device_source(src)


def test_the_readme_sender_example_streams_valid_samples():
    """The 10-line sender of README.md, run as written (port, length and rate shortened)."""
    import pathlib
    import re

    readme = (pathlib.Path(__file__).parents[2] / "README.md").read_text()
    section = readme[readme.index("### Streaming a device over UDP") :]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    assert code.count("\n") <= 11 and "struct.pack" in code
    src = UDPSource(port=0)
    src.open()
    try:
        code = code.replace("9870", str(src.port)).replace("range(1000)", "range(20)")
        exec(compile(code.replace("time.sleep(0.01)", "time.sleep(0.002)"), "README", "exec"), {})
        c = wait_received(src, 20)
        s = src.latest()
        assert c["received"] == 20 and c["accepted"] + c["flood_dropped"] == 20
        assert s.seq == 19 and s.engaged and not s.start and not s.estop
        assert s.position_mm[0] == 50.0 * math.sin(s.t_device_s) and s.position_mm[1] == 0.0
    finally:
        src.close()


def test_the_replay_tool_streams_a_file_over_udp(tmp_path):
    """``python -m cosurg.operators.udp FILE`` in a real subprocess, received here."""
    import subprocess
    import sys

    f = tmp_path / "line.csv"
    f.write_text("t,x,y,z\n0,0,0,0\n0.3,30,0,-3\n")
    src = UDPSource(port=0)
    src.open()
    try:
        seen = []
        p = subprocess.Popen(
            [sys.executable, "-m", "cosurg.operators.udp", str(f), "--port", str(src.port)],
            stdout=subprocess.PIPE,
            text=True,
        )
        while p.poll() is None:
            s = src.latest()
            if s is not None and (not seen or s.seq != seen[-1].seq):
                seen.append(s)
            time.sleep(0.002)
        out = p.stdout.read()
        n = int(out.split()[1])
        c = wait_received(src, n)
        assert p.returncode == 0 and c["received"] == n and c["accepted"] + c["flood_dropped"] == n
        assert src.latest().position_mm.tolist() == [30.0, 0.0, -3.0]
        assert seen[0].start and not seen[-1].start and all(s.engaged for s in seen)
        for s in seen:  # every sample is on the file's line
            x, y, z = s.position_mm
            assert y == 0.0 and abs(z + x / 10.0) < 1e-9 and 0.0 <= x <= 30.0
    finally:
        src.close()
    bad = subprocess.run(
        [sys.executable, "-m", "cosurg.operators.udp", str(tmp_path / "none.csv")],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2 and "no such replay file" in bad.stderr


def test_receive_time_is_the_kernel_arrival_time_not_when_the_thread_got_to_it():
    """A datagram that waits 80 ms in the socket buffer (receiver thread stopped) keeps its
    arrival time, so a late-read sample is not taken as fresh."""
    import os
    import threading

    src = UDPSource(port=0)
    src.open()
    try:
        src._stop = True  # stop the receiver thread, keep the socket
        os.write(src._wake[1], b"x")
        src._thread.join()
        os.read(src._wake[0], 16)
        with UDPSender(port=src.port) as tx:
            t_sent = time.monotonic()
            tx.send(GOOD)
        time.sleep(0.08)
        t_restart = time.monotonic()
        src._stop = False
        src._thread = threading.Thread(target=src._run, daemon=True)
        src._thread.start()
        wait_received(src, 1)
        s = src.latest()
        assert s is not None and s.position_mm.tolist() == GOOD
        assert t_sent - 0.001 <= s.t_recv_s <= t_sent + 0.005
        assert s.t_recv_s < t_restart - 0.07
    finally:
        src.close()


def test_serial_arithmetic_can_accept_a_sequence_number_twice(source):
    """Each is newer than the one before (in steps < 2**31), so all four are valid."""
    seqs = [0, 2**31 - 1, 2**32 - 2, 0]
    got = []
    for i, q in enumerate(seqs):
        burst(source, [pack_sample([float(i), 0.0, 0.0], q)])
        got.append((source.latest().seq, source.latest().position_mm[0]))
    assert got == [(0, 0.0), (2**31 - 1, 1.0), (2**32 - 2, 2.0), (0, 3.0)]
    assert source.counters()["stale_seq"] == 0


def test_a_flood_beyond_the_socket_buffer_is_counted_as_kernel_dropped():
    """Receiver thread stopped, 2000 datagrams sent: the kernel keeps what fits in the small
    buffer and counts the rest; every datagram is either received or kernel_dropped."""
    import os
    import threading

    src = UDPSource(port=0)
    src.open()
    try:
        src._stop = True
        os.write(src._wake[1], b"x")
        src._thread.join()
        os.read(src._wake[0], 16)
        with UDPSender(port=src.port) as tx:
            for i in range(2000):
                tx.send([float(i), 0.0, 0.0])
            src._stop = False
            src._thread = threading.Thread(target=src._run, daemon=True)
            src._thread.start()
            time.sleep(0.2)
            tx.send([-1.0, 0.0, 0.0])  # queued after the drops: it carries their count
        deadline = time.monotonic() + 5.0
        c = src.counters()
        while c["received"] + c["kernel_dropped"] < 2001 and time.monotonic() < deadline:
            time.sleep(0.01)
            c = src.counters()
        print(f"\nsocket buffer held {c['received'] - 1} of 2000 datagrams")
        assert c["received"] + c["kernel_dropped"] == 2001
        assert 50 < c["received"] < 1000 and c["kernel_dropped"] > 1000
        assert src.latest().position_mm[0] == -1.0
        assert c["received"] == c["accepted"] + c["flood_dropped"]
    finally:
        src.close()
