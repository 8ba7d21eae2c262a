"""The universal device: hand samples streamed over UDP (issue #7 §4).

Any driver (omega.7 through the Force Dimension SDK, a Touch through OpenHaptics, a dVRK
MTM through ROS, a phone) can stream to :class:`UDPSource`. One datagram per sample,
42 bytes, little-endian (``struct`` format ``"<4sBBIdddd"``):

======  ======  =========  =====================================================
offset  size    type       field
======  ======  =========  =====================================================
0       4       bytes      magic ``b"CSRG"``
4       1       u8         version = 1
5       1       u8         flags: bit 0 clutch engaged, bit 1 start/next,
                           bit 2 e-stop; bits 3-7 must be 0
6       4       u32        sequence number (wraps around at 2**32)
10      8       f64        device time [s] (NaN if none; not used for control)
18      24      3 x f64    x, y, z: handle position in the device frame [mm]
======  ======  =========  =====================================================

**Rejected and counted, never applied** (:meth:`UDPSource.counters`, checked in this order):
``bad_size`` (not 42 bytes), ``bad_magic``, ``bad_version``, ``bad_flags`` (a reserved bit
set), ``non_finite`` (NaN or inf in x, y, z), ``out_of_range`` (|coordinate| > 10 000 mm),
``stale_seq`` (sequence number not newer than the newest valid one, in serial-number
arithmetic (RFC 1982): newer means ``0 < (seq - last) mod 2**32 < 2**31``; so duplicates,
replays and reordered datagrams are dropped, and wrap-around is handled), and
``flood_dropped``: a valid sample replaced by a newer one before the control loop read it
(the loop always gets the newest; the rest of a flood beyond the loop's rate is counted here;
so are samples that arrive while nothing reads, e.g. between trials: store the per-trial
differences, :meth:`~cosurg.operators.live.LiveInput.trial_counters`).
``received == accepted + sum(rejections)`` at every instant. ``kernel_dropped`` (Linux)
counts datagrams the kernel dropped because the small socket buffer (:data:`RCVBUF_BYTES`)
was full: they were never received.

A sender that restarts from a low sequence number is accepted again once the stream has
been silent for ``resync_after_s`` (1 s; counted in ``resyncs``): by then
:class:`~cosurg.operators.live.LiveInput` is in dropout and waits for a clutch re-engage.

**Receive time.** On Linux, with the default clock, ``t_recv_s`` is the kernel's arrival
time of the datagram (``SO_TIMESTAMPNS``, moved onto ``time.monotonic``), not the time the
receiver thread got to it: a datagram that waited in the socket buffer (a starved thread, a
flood) is as old as it really is, and :class:`~cosurg.operators.live.LiveInput` treats it
as a dropout. Elsewhere, or with another ``clock``, it is the time it was read.

**Threading** (chosen and measured, see ``benchmarks/bench_udp.py``): a daemon receiver
thread blocks in ``select`` on the socket, drains every pending datagram into one
preallocated buffer, validates each and publishes the newest valid one under a lock;
:meth:`UDPSource.latest` only tries that lock (never waits: if the thread holds it, it
returns the sample it returned before), so the control loop's cost does not depend on
what the network sends. The thread wakes at most ``max_rate_hz`` times per second (a flood
is drained in batches, bounding the GIL hand-overs the control loop sees): only after a
drain that found more than one datagram waiting (a backlog) does it wait out the rest of
``1 / max_rate_hz`` before the next drain, so a stream that is not a flood is handled as
soon as each datagram arrives.

It binds 127.0.0.1 by default; ``port=0`` takes a free port, and :attr:`UDPSource.port`
gives the port it really took once opened.
"""

from __future__ import annotations

import math
import os
import select
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable
from types import TracebackType

import numpy as np
from numpy.typing import ArrayLike

from cosurg.errors import ConfigError, DeviceError
from cosurg.operators.live import MAX_COORD_MM, RawSample

FORMAT = "<4sBBIdddd"
"""``struct`` format of a datagram."""
DATAGRAM_SIZE = struct.calcsize(FORMAT)
assert DATAGRAM_SIZE == 42
MAGIC = b"CSRG"
VERSION = 1
FLAG_ENGAGED = 0x01
FLAG_START = 0x02
FLAG_ESTOP = 0x04
_FLAGS_KNOWN = FLAG_ENGAGED | FLAG_START | FLAG_ESTOP
_U32 = 1 << 32
_HALF = 1 << 31
DEFAULT_PORT = 9870

REJECTIONS = (
    "bad_size",
    "bad_magic",
    "bad_version",
    "bad_flags",
    "non_finite",
    "out_of_range",
    "stale_seq",
    "flood_dropped",
)
"""The rejection counters of :class:`UDPSource`, in the order they are checked."""

_PACK = struct.Struct(FORMAT)
_TIMESPEC = struct.Struct("@qq")  # struct timespec of SCM_TIMESTAMPNS (64-bit Linux)
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # 35 on Linux
_SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)  # 40 on Linux: kernel drop count
_U32_NATIVE = struct.Struct("=I")
RCVBUF_BYTES = 128 * 1024
"""Socket receive buffer asked for (Linux doubles it: about 300 datagrams). Small on
purpose: when the receiver falls behind (a flood, a starved thread) the kernel keeps the
*oldest* datagrams and drops new ones, so the buffer bounds how old the backlog can get."""
_BATCH = 1024  # datagrams drained per lock acquisition at most


def pack_sample(
    position_mm: ArrayLike,
    seq: int,
    *,
    t_device_s: float = math.nan,
    engaged: bool = True,
    start: bool = False,
    estop: bool = False,
    flags: int | None = None,
    version: int = VERSION,
    magic: bytes = MAGIC,
) -> bytes:
    """One datagram (42 bytes). ``flags``, ``version`` and ``magic`` override for tests.

    Args:
        position_mm: (3,) handle position, device frame [mm].
        seq: sequence number (taken modulo 2**32).
    """
    x, y, z = (float(v) for v in np.asarray(position_mm, dtype=np.float64).reshape(3))
    if flags is None:
        flags = (
            (FLAG_ENGAGED if engaged else 0)
            | (FLAG_START if start else 0)
            | (FLAG_ESTOP if estop else 0)
        )
    return _PACK.pack(magic, version, flags, seq % _U32, float(t_device_s), x, y, z)


def classify(datagram: bytes | bytearray | memoryview) -> str:
    """The stateless verdict on one datagram: "ok" or the first rejection reason that applies.

    (``stale_seq`` and ``flood_dropped`` need the stream's state and are not returned.)
    """
    if len(datagram) != DATAGRAM_SIZE:
        return "bad_size"
    magic, version, flags, _seq, _t, x, y, z = _PACK.unpack(datagram)
    return _check_fields(magic, version, flags, x, y, z)


def _check_fields(magic: bytes, version: int, flags: int, x: float, y: float, z: float) -> str:
    if magic != MAGIC:
        return "bad_magic"
    if version != VERSION:
        return "bad_version"
    if flags & ~_FLAGS_KNOWN:
        return "bad_flags"
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        return "non_finite"
    if abs(x) > MAX_COORD_MM or abs(y) > MAX_COORD_MM or abs(z) > MAX_COORD_MM:
        return "out_of_range"
    return "ok"


def seq_newer(seq: int, last: int) -> bool:
    """True if u32 ``seq`` is newer than ``last`` (serial-number arithmetic, RFC 1982)."""
    d = (seq - last) % _U32
    return 0 < d < _HALF


class UDPSource:
    """Samples from UDP datagrams (see the module docstring).

    Args:
        host: address to bind (127.0.0.1; anything else exposes the device to the network).
        port: UDP port (9870; 0 takes a free one, read it back from :attr:`port`).
        max_rate_hz: at most this many receiver wake-ups per second [Hz] (1000: the loop's
            top rate; more frequent datagrams are drained in batches).
        resync_after_s: after this much silence any sequence number is accepted [s].
        clock: receive-time clock (``time.monotonic``).
        name: label of the source.
    """

    has_clutch = True

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        max_rate_hz: float = 1000.0,
        *,
        resync_after_s: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
        name: str = "udp",
    ) -> None:
        if not (isinstance(port, int) and 0 <= port <= 65535):
            raise ConfigError(f"udp port: expected an integer in 0..65535, got {port!r}")
        if not (math.isfinite(max_rate_hz) and max_rate_hz > 0.0):
            raise ConfigError(f"udp max_rate_hz: expected a finite rate > 0 Hz, got {max_rate_hz}")
        if not (math.isfinite(resync_after_s) and resync_after_s > 0.0):
            raise ConfigError(
                f"udp resync_after_s: expected a finite time > 0 s, got {resync_after_s}"
            )
        self.name = name
        self.host = str(host)
        self._port = int(port)
        self.max_rate_hz = float(max_rate_hz)
        self.resync_after_s = float(resync_after_s)
        self._clock = clock
        self._lock = threading.Lock()
        self._sock: socket.socket | None = None
        self._wake: tuple[int, int] | None = None
        self._thread: threading.Thread | None = None
        self._stop = False
        self._sample: RawSample | None = None
        self._unread = False
        self._returned: RawSample | None = None
        self.error: str | None = None
        self._kernel_ts = False
        self._kernel_dropped = 0
        self._counts = dict.fromkeys(("received", "valid", "resyncs", *REJECTIONS), 0)

    @property
    def port(self) -> int:
        """The bound port once opened (the requested one before)."""
        return self._port

    @property
    def address(self) -> tuple[str, int]:
        """(host, port) the socket is bound to, from ``getsockname`` once opened."""
        if self._sock is None:
            return (self.host, self._port)
        h, p = self._sock.getsockname()[:2]
        return (str(h), int(p))

    def open(self) -> None:
        """Bind the socket and start the receiver thread (idempotent).

        Raises:
            DeviceError: the address cannot be bound (e.g. the port is in use).
        """
        if self._thread is not None:
            return
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
            self._kernel_ts = False
            if sys.platform.startswith("linux"):
                sock.setsockopt(socket.SOL_SOCKET, _SO_RXQ_OVFL, 1)
                if self._clock is time.monotonic:
                    sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
                    self._kernel_ts = True
            sock.bind((self.host, self._port))
        except OSError as exc:
            sock.close()
            raise DeviceError(
                f"udp device: cannot bind {self.host}:{self._port} ({exc}); "
                "expected a free local UDP port (see --udp-port)"
            ) from None
        sock.setblocking(False)
        self._sock = sock
        self._port = int(sock.getsockname()[1])
        self._wake = os.pipe()
        self._stop = False
        self._thread = threading.Thread(
            target=self._run, name=f"cosurg-udp-{self._port}", daemon=True
        )
        self._thread.start()

    def latest(self) -> RawSample | None:
        """Newest valid sample (never waits for the receiver thread)."""
        if self._lock.acquire(blocking=False):
            s = self._sample
            self._unread = False
            self._lock.release()
            self._returned = s
            return s
        return self._returned

    def counters(self) -> dict[str, int]:
        """received, accepted, one count per reason of :data:`REJECTIONS`, resyncs, and
        kernel_dropped: datagrams the kernel dropped because the socket buffer was full
        (never received; Linux reports it with the next datagram queued after the drops)."""
        with self._lock:
            c = dict(self._counts)
        valid = c.pop("valid")
        return {
            "received": c["received"],
            "accepted": valid - c["flood_dropped"],
            **{k: c[k] for k in REJECTIONS},
            "resyncs": c["resyncs"],
            "kernel_dropped": self._kernel_dropped,
        }

    def close(self) -> None:
        """Stop the thread and close the socket (idempotent)."""
        t, self._thread = self._thread, None
        if t is not None:
            self._stop = True
            assert self._wake is not None
            os.write(self._wake[1], b"x")
            t.join(timeout=2.0)
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        if self._wake is not None:
            for fd in self._wake:
                os.close(fd)
            self._wake = None

    # -- receiver thread ------------------------------------------------------------------

    def _run(self) -> None:
        try:
            self._receive()
        except Exception as exc:  # a bug, not the network: stop (a dropout) and say why
            self.error = f"udp receiver stopped: {type(exc).__name__}: {exc}"

    def _receive(self) -> None:
        sock = self._sock
        assert sock is not None and self._wake is not None
        wake_fd = self._wake[0]
        fds = [sock.fileno(), wake_fd]
        sock_fd = fds[0]
        buf = bytearray(DATAGRAM_SIZE + 1)  # one more: a longer datagram reads as too long
        unpack_from = _PACK.unpack_from
        clock = self._clock
        kernel_ts = self._kernel_ts
        anc_size = socket.CMSG_SPACE(16) + socket.CMSG_SPACE(4)
        linux = sys.platform.startswith("linux")
        wall = time.time
        min_wake_s = 1.0 / self.max_rate_hz
        last_wake = -math.inf
        burst = False
        last_seq = -1
        t_last_valid = -math.inf
        local = dict.fromkeys(self._counts, 0)
        while not self._stop:
            ready, _, _ = select.select(fds, [], [])
            if self._stop:
                break
            if sock_fd not in ready:
                continue
            if burst:  # the last drain found a backlog: a flood, wake at most max_rate_hz
                wait = last_wake + min_wake_s - clock()
                if wait > 0.0:
                    time.sleep(wait)
            last_wake = clock()
            n_drained = 0
            drained = False
            while not drained:
                newest: RawSample | None = None
                for k in local:
                    local[k] = 0
                for _ in range(_BATCH):
                    try:
                        if linux:
                            n, anc, _, _ = sock.recvmsg_into([buf], anc_size)
                        else:
                            n = sock.recv_into(buf)
                    except (BlockingIOError, InterruptedError):
                        drained = True
                        break
                    except OSError:
                        return  # socket closed under us: close() is running
                    now = clock()
                    if linux and anc:
                        for _, kind, data in anc:
                            if kind == _SO_TIMESTAMPNS and kernel_ts:
                                # the kernel's arrival time (wall clock) on the monotonic
                                # clock: a datagram that waited in the buffer is as old as it is
                                sec, nsec = _TIMESPEC.unpack_from(data)
                                now = min(sec + 1e-9 * nsec - (wall() - now), now)
                            elif kind == _SO_RXQ_OVFL:
                                self._kernel_dropped = _U32_NATIVE.unpack_from(data)[0]
                    n_drained += 1
                    local["received"] += 1
                    if n != DATAGRAM_SIZE:
                        local["bad_size"] += 1
                        continue
                    magic, version, flags, seq, t_dev, x, y, z = unpack_from(buf)
                    verdict = _check_fields(magic, version, flags, x, y, z)
                    if verdict != "ok":
                        local[verdict] += 1
                        continue
                    if last_seq >= 0 and not seq_newer(seq, last_seq):
                        if now - t_last_valid <= self.resync_after_s:
                            local["stale_seq"] += 1
                            continue
                        local["resyncs"] += 1
                    last_seq, t_last_valid = seq, now
                    local["valid"] += 1
                    if newest is not None:
                        local["flood_dropped"] += 1
                    p = np.array((x, y, z))
                    p.flags.writeable = False
                    newest = RawSample(
                        p,
                        t_dev,
                        now,
                        bool(flags & FLAG_ENGAGED),
                        bool(flags & FLAG_START),
                        bool(flags & FLAG_ESTOP),
                        seq,
                    )
                with self._lock:
                    for k, v in local.items():
                        self._counts[k] += v
                    if newest is not None:
                        if self._unread:
                            self._counts["flood_dropped"] += 1
                        self._sample = newest
                        self._unread = True
            burst = n_drained > 1


class UDPSender:
    """A minimal sender of :func:`pack_sample` datagrams (tests, examples, relays).

    Args:
        host: destination (127.0.0.1).
        port: destination port (9870).
        seq: first sequence number.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = DEFAULT_PORT, seq: int = 0) -> None:
        self.address = (host, int(port))
        self.seq = int(seq) % _U32
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def send(
        self,
        position_mm: ArrayLike,
        *,
        engaged: bool = True,
        start: bool = False,
        estop: bool = False,
        t_device_s: float | None = None,
    ) -> int:
        """Send one sample with the next sequence number; returns the number used."""
        seq = self.seq
        t = time.monotonic() if t_device_s is None else t_device_s
        self._sock.sendto(
            pack_sample(position_mm, seq, t_device_s=t, engaged=engaged, start=start, estop=estop),
            self.address,
        )
        self.seq = (seq + 1) % _U32
        return seq

    def send_raw(self, datagram: bytes) -> None:
        """Send arbitrary bytes (for tests of the receiver's checks)."""
        self._sock.sendto(datagram, self.address)

    def close(self) -> None:
        self._sock.close()

    def __enter__(self) -> UDPSender:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def stream_file(
    file: str,
    host: str = "127.0.0.1",
    port: int = DEFAULT_PORT,
    rate_hz: float = 100.0,
    *,
    start: bool = True,
) -> int:
    """Send a ``t,x,y,z`` CSV (device frame, mm) over UDP in real time, clutch engaged.

    The replay tool: ``python -m cosurg.operators.udp FILE [--port 9870] [--rate-hz 100]``.
    Samples are the file interpolated at ``rate_hz`` (as :class:`ReplaySource` plays it); with
    ``start`` the first 50 ms also carry the start button. Returns the datagrams sent.

    Raises:
        DataError: the file is missing or malformed.
    """
    from cosurg.operators.replay import ReplaySource

    if not (math.isfinite(rate_hz) and rate_hz > 0.0):
        raise ConfigError(f"udp stream rate_hz: expected a finite rate > 0 Hz, got {rate_hz}")
    replay = ReplaySource(file)
    n = 0
    with UDPSender(host, port, seq=int(time.monotonic() * 1e5)) as tx:
        replay.open()
        t0 = t_next = time.monotonic()
        while True:
            s = replay.latest()
            assert s is not None
            tx.send(s.position_mm, start=start and t_next - t0 < 0.05)
            n += 1
            if replay.finished:
                return n
            t_next += 1.0 / rate_hz
            time.sleep(max(t_next - time.monotonic(), 0.0))


def main(argv: list[str] | None = None) -> int:
    """``python -m cosurg.operators.udp FILE``: stream a hand trajectory to ``cosurg live``."""
    import argparse
    import sys

    from cosurg.errors import CosurgError

    ap = argparse.ArgumentParser(
        prog="python -m cosurg.operators.udp",
        description="Stream a t,x,y,z CSV (device frame, mm) to cosurg live --device udp.",
    )
    ap.add_argument("file")
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=DEFAULT_PORT)
    ap.add_argument("--rate-hz", type=float, default=100.0)
    ap.add_argument("--no-start", action="store_true", help="do not press start at first")
    a = ap.parse_args(argv)
    try:
        n = stream_file(a.file, a.host, a.port, a.rate_hz, start=not a.no_start)
    except CosurgError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"sent {n} samples to {a.host}:{a.port}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
