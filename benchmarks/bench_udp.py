"""UDP device: receive latency, cost per call, loop jitter under a flood, dropout detection.

Run: ``.venv/bin/python benchmarks/bench_udp.py [--seconds 3]``. A sender runs in a
separate process (as a device driver would) and stamps each datagram's device time with
``time.monotonic()``, which is system-wide, so the latencies compare two processes' clocks.
The "loop" is a 1 kHz loop paced by ``time.sleep`` on absolute deadlines, like the
real-time loop of ``cosurg live``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
import timeit

import numpy as np

from cosurg.operators.live import LiveInput
from cosurg.operators.udp import UDPSource

SENDER = """
import sys, time
from cosurg.operators.udp import UDPSender
port, rate, seconds = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
n_open = int(sys.argv[4])  # the first n_open samples with the clutch open (a re-engage)
# a start seq that grows with time, so that each new sender is newer than the last one
tx = UDPSender(port=port, seq=int(time.monotonic() * 1e5) % 2**32)
t_end = time.monotonic() + seconds
t_next = time.monotonic()
while time.monotonic() < t_end:
    now = time.monotonic()
    tx.send([1.0, 2.0, 3.0], t_device_s=now, engaged=n_open <= 0)
    n_open -= 1
    if rate > 0:
        t_next += 1.0 / rate
        time.sleep(max(t_next - time.monotonic(), 0.0))
"""


def sender(port: int, rate_hz: float, seconds: float, n_open: int = 0) -> subprocess.Popen[bytes]:
    """rate_hz 0 = as fast as possible (a flood); n_open first samples with the clutch open."""
    args = [str(port), str(rate_hz), str(seconds), str(n_open)]
    return subprocess.Popen([sys.executable, "-c", SENDER, *args])


def pct(a: list[float] | np.ndarray, scale: float = 1e6) -> str:
    x = np.asarray(a) * scale
    return f"p50 {np.percentile(x, 50):7.1f}  p99 {np.percentile(x, 99):7.1f}  max {x.max():7.1f}"


def loop(dev: LiveInput, seconds: float, period_s: float = 0.001):
    """Run a sleep-paced loop; returns (period errors [s], latencies seen [s], log)."""
    start = np.zeros(3)
    errs, lat_recv, lat_seen = [], [], []
    seen = -1
    t_next = time.monotonic() + period_s
    t_end = t_next + seconds
    while t_next < t_end:
        d = t_next - time.monotonic()
        if d > 0:
            time.sleep(d)
        now = time.monotonic()
        errs.append(now - t_next)
        dev.read(0.0, start)
        s = dev.source.latest()
        if s is not None and s.seq != seen:
            seen = s.seq
            lat_recv.append(s.t_recv_s - s.t_device_s)
            lat_seen.append(now - s.t_device_s)
        t_next += period_s
    return errs, lat_recv, lat_seen


def main(seconds: float = 3.0) -> dict[str, float]:
    src = UDPSource(port=0)
    dev = LiveInput(src)
    dev.open()
    start = np.zeros(3)
    dev.reset(np.array([start, start + 1]), start, start + 1, 0.001)
    out: dict[str, float] = {}

    # 1. a 1 kHz device stream read by a 1 kHz loop
    p = sender(src.port, 1000.0, seconds + 1.0)
    time.sleep(0.5)
    errs, lat_recv, lat_seen = loop(dev, seconds)
    p.wait()
    print(f"1 kHz stream, 1 kHz loop ({len(lat_recv)} samples seen)")
    print(f"  sender -> kernel arrival (t_recv_s) [us] {pct(lat_recv)}")
    print(f"  sender -> seen by the loop [us]         {pct(lat_seen)}  (incl. the loop's wait)")
    print(f"  loop period error [us]                  {pct(errs)}")
    out["recv_latency_p50_s"] = float(np.percentile(lat_recv, 50))
    out["recv_latency_p99_s"] = float(np.percentile(lat_recv, 99))
    out["loop_err_p99_s"] = float(np.percentile(errs, 99))

    # 1b. arrival -> published by the receiver thread, seen by a reader polling every 50 us
    p = sender(src.port, 1000.0, 3.0)
    t_give_up = time.monotonic() + 10.0  # wait for the sender's first sample
    while time.monotonic() < t_give_up:
        s = src.latest()
        if s is not None and time.monotonic() - s.t_recv_s < 0.01:
            break
        time.sleep(0.001)
    pub, seen, t_end = [], src.latest().seq, time.monotonic() + 1.0
    while time.monotonic() < t_end:
        s = src.latest()
        if s is not None and s.seq != seen:
            seen = s.seq
            pub.append(time.monotonic() - s.t_recv_s)
        time.sleep(50e-6)
    p.wait()
    print(f"  kernel arrival -> latest() (50 us poll) [us] {pct(pub)}")
    out["publish_latency_p50_s"] = float(np.percentile(pub, 50))
    out["publish_latency_p99_s"] = float(np.percentile(pub, 99))

    # 2. cost per call
    n = 20000
    t_latest = timeit.timeit(src.latest, number=n) / n
    dev.reset(np.array([start, start + 1]), start, start + 1, 0.001)
    t_read = timeit.timeit(lambda: dev.read(0.0, start), number=n) / n
    print(
        f"UDPSource.latest() {t_latest * 1e6:.2f} us;  LiveInput.read() {t_read * 1e6:.2f} us "
        f"(reason {dev.status.reason!r}: the stream has stopped)"
    )
    out["latest_s"], out["read_s"] = t_latest, t_read

    # 3. the same loop while a sender floods as fast as it can
    c0 = src.counters()
    p = sender(src.port, 0.0, seconds + 1.0)
    time.sleep(0.5)
    errs, _, lat_seen = loop(dev, seconds)
    p.wait()
    time.sleep(0.1)
    c1 = src.counters()
    n_flood = c1["received"] - c0["received"]
    print(
        f"flood: {n_flood / (seconds + 1.0):.0f} datagrams/s received, "
        f"{c1['flood_dropped'] - c0['flood_dropped']} flood_dropped, "
        f"{c1['kernel_dropped'] - c0['kernel_dropped']} kernel_dropped"
    )
    print(f"  loop period error under flood [us] {pct(errs)}")
    print(f"  sender -> seen by the loop [us]    {pct(lat_seen)}")
    out["flood_rate_hz"] = n_flood / (seconds + 1.0)
    out["flood_loop_err_p99_s"] = float(np.percentile(errs, 99))

    # 4. dropout detection: stop a 500 Hz stream, time until the loop holds
    delays = []
    for _ in range(10):
        # after the previous dropout the UDP device (it has a clutch) resumes only on a
        # re-engage: the sender starts with the clutch open for 20 samples
        p = sender(src.port, 500.0, 0.3, n_open=20)
        time.sleep(0.2)
        dev.reset(np.array([start, start + 1]), start, start + 1, 0.001)
        seen_ok = False
        t_next = time.monotonic()
        t_give_up = t_next + 10.0
        while time.monotonic() < t_give_up:  # the loop runs while the sender stops
            dev.read(0.0, start)
            seen_ok = seen_ok or dev.status.reason == "ok"
            if seen_ok and dev.status.reason == "dropout":
                delays.append(time.monotonic() - src.latest().t_recv_s)
                break
            t_next += 0.001
            time.sleep(max(t_next - time.monotonic(), 0.0))
        p.wait()
    print(
        f"dropout detected after the last sample [ms] (timeout 30 ms, 1 kHz loop) "
        f"{pct(delays, 1e3)}"
    )
    out["dropout_detect_max_s"] = max(delays)
    dev.close()
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    main(ap.parse_args().seconds)
