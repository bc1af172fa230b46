"""ATI Net F/T (and Axia, Ethernet F/T) over RDT, Raw Data Transfer on UDP port 49152: pure
codecs, the driver and a simulated node (docs/hardware.md).

RDT, network byte order, as ATI's Net F/T manual and the public drivers (ros-drivers
``netft_rdt_driver``, cisst ``sawATIForceSensor``, ViSP) define it:

- request, host to sensor, 8 bytes: ``uint16 header = 0x1234``, ``uint16 command``,
  ``uint32 sample_count`` (0 = without end); commands 0x0000 stop, 0x0002 start high-speed
  real-time streaming, 0x0003 buffered, 0x0004 multi-unit, 0x0041 reset the threshold latch,
  0x0042 set the software bias (a tare in the box);
- record, sensor to host, 36 bytes: ``uint32 rdt_sequence``, ``uint32 ft_sequence``,
  ``uint32 status``, ``int32 Fx, Fy, Fz, Tx, Ty, Tz`` in counts (the box applies the
  calibration matrix: counts per force and per torque, 1,000,000 for most transducers, are
  read from its web page or set in :class:`NetFTConfig`).

The driver is an :class:`forcelfd.interfaces.FTSensor`: the six counts are its ``gauges``
and its calibration is the diagonal ``1 / counts`` (:class:`forcelfd.ftcal.FTCalibration`
with an identity matrix), so a host bias, the payload compensation and the session's
calibration metadata work as with NETCANOEM.  The simulated node streams records from a
gauge source on a loopback UDP socket from its own thread, as the box does.
"""

from __future__ import annotations

import select
import socket
import struct
import threading
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from forcelfd.errors import ConfigError, DeviceError, DeviceTimeoutError, ProtocolError
from forcelfd.ftcal import FTCalibration
from forcelfd.interfaces import DeviceStats, FTSample, FTSensor

from .driver_base import HostBias, ReadOnRequest

RDT_PORT = 49152
RDT_HEADER = 0x1234
CMD_STOP, CMD_START_RT, CMD_START_BUFFERED, CMD_START_MULTI = 0x0000, 0x0002, 0x0003, 0x0004
CMD_RESET_LATCH, CMD_SET_BIAS = 0x0041, 0x0042
COMMANDS = {CMD_STOP: "stop", CMD_START_RT: "start real-time", CMD_START_BUFFERED: "start buffered",
            CMD_START_MULTI: "start multi-unit", CMD_RESET_LATCH: "reset latch", CMD_SET_BIAS: "set bias"}
_REQ = struct.Struct(">HHI")
_REC = struct.Struct(">III6i")
REQUEST_SIZE, RECORD_SIZE = _REQ.size, _REC.size  # 8, 36
STATUS_ERROR = 0x80000000  # the status word's top bit: the box reports an error (the rest say which)


def encode_request(command: int, sample_count: int = 0) -> bytes:
    return _REQ.pack(RDT_HEADER, command, sample_count)


def decode_request(data: bytes) -> tuple[int, int]:
    """(command, sample_count); ProtocolError for a datagram that is not an RDT request."""
    if len(data) != REQUEST_SIZE:
        raise ProtocolError(f"RDT request of {len(data)} bytes, expected {REQUEST_SIZE}")
    header, command, count = _REQ.unpack(data)
    if header != RDT_HEADER:
        raise ProtocolError(f"RDT request header 0x{header:04X}, expected 0x{RDT_HEADER:04X}")
    return command, count


def encode_record(rdt_sequence: int, ft_sequence: int, status: int, counts) -> bytes:
    return _REC.pack(rdt_sequence & 0xFFFFFFFF, ft_sequence & 0xFFFFFFFF, status & 0xFFFFFFFF,
                     *(int(c) for c in counts))


def decode_record(data: bytes) -> tuple[int, int, int, tuple[int, ...]]:
    """(rdt_sequence, ft_sequence, status, six counts); ProtocolError for another size."""
    if len(data) != RECORD_SIZE:
        raise ProtocolError(f"RDT record of {len(data)} bytes, expected {RECORD_SIZE}")
    rdt, ft, status, *counts = _REC.unpack(data)
    return rdt, ft, status, tuple(counts)


@dataclass(frozen=True)
class NetFTConfig:
    """A Net F/T box.  ``host`` / ``port``: its address (the box's default is 192.168.1.1).
    ``counts_per_force`` / ``counts_per_torque``: the box's configuration (its web page).
    ``reply_timeout_s``: a read waits this long for a record when none has come since the
    last read (the box streams at up to 7 kHz: at 1 kHz one is always there).
    ``connect_timeout_s``: waiting for the first record after the start command."""

    host: str = "192.168.1.1"
    port: int = RDT_PORT
    counts_per_force: int = 1_000_000
    counts_per_torque: int = 1_000_000
    reply_timeout_s: float = 0.0005
    connect_timeout_s: float = 0.5
    serial: str = "NETFT"

    def __post_init__(self):
        if not isinstance(self.port, int) or not 0 < self.port < 65536:
            raise ConfigError(f"Net F/T port {self.port!r} must be 1-65535")
        if self.counts_per_force <= 0 or self.counts_per_torque <= 0:
            raise ConfigError("Net F/T counts per force and per torque must be positive")
        if not 0 < self.reply_timeout_s <= 1 or not 0 < self.connect_timeout_s <= 30:
            raise ConfigError("Net F/T reply_timeout_s must be in (0, 1] s and connect_timeout_s in (0, 30] s")

    @classmethod
    def parse(cls, link: str, **kwargs) -> "NetFTConfig":
        """``"HOST[:PORT]"`` (``forcelfd teleop --ft-device ati-netft --ft-bus 192.168.1.1``)."""
        text = str(link).removeprefix("netft:")
        host, _, port = text.rpartition(":") if text.count(":") == 1 else (text, "", "")
        try:
            return cls(host=host or text, port=int(port) if port else RDT_PORT, **kwargs)
        except ValueError:
            raise ConfigError(f"a Net F/T address is HOST or HOST:PORT, got {link!r}") from None


class NetFTDriver(ReadOnRequest, HostBias, FTSensor):
    """A Net F/T box over RDT (UDP).  ``connect()`` starts real-time streaming and waits for
    the first record; ``read()`` takes the newest record that came since the last read
    (older ones are counted in ``skipped``; a gap in ``rdt_sequence`` in ``lost``), waiting up
    to ``reply_timeout_s`` when none did: none then is a stale sample.  ``disconnect()`` stops
    the stream.  ``clock_ns``: the samples' times (default ``time.monotonic_ns``)."""

    def __init__(self, config: NetFTConfig = NetFTConfig(), clock_ns: Callable[[], int] | None = None):
        self.config = config
        self.name = f"Net F/T {config.host}:{config.port}"
        self.clock_ns = clock_ns or time.monotonic_ns
        self.calibration = FTCalibration(matrix=np.eye(6), counts_per_force=config.counts_per_force,
                                         counts_per_torque=config.counts_per_torque, serial=config.serial)
        self.serial = config.serial
        self.stats = DeviceStats()
        self.skipped = self.lost = 0
        self._sock: socket.socket | None = None
        self._bias = np.zeros(6)
        self._last_rdt: int | None = None
        self._last = (np.zeros(6), np.zeros(6), 0)
        self._requested = False

    # --- lifecycle ------------------------------------------------------------------
    @property
    def is_connected(self) -> bool:
        return self._sock is not None

    def _connect(self) -> None:
        cfg = self.config
        try:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.connect((cfg.host, cfg.port))
            sock.setblocking(False)
        except OSError as err:
            raise DeviceError(f"{self.name}: cannot open a UDP socket to it: {err.strerror or err}") from err
        self._sock = sock
        try:
            self._send(CMD_START_RT)
            if self._wait(cfg.connect_timeout_s) is None:
                raise DeviceTimeoutError(f"{self.name} sent no RDT record within {cfg.connect_timeout_s:g} s of the "
                                         "start command; check its address, that RDT is enabled on its "
                                         "communication page, and the host's firewall (UDP 49152)")
        except BaseException:
            self._close()
            raise

    def _disconnect(self) -> None:
        try:
            self._send(CMD_STOP)
        except DeviceError:
            pass
        self._close()

    def _close(self) -> None:
        self._requested = False
        sock, self._sock = self._sock, None
        if sock is not None:
            sock.close()

    def _send(self, command: int, count: int = 0) -> None:
        try:
            self._sock.send(encode_request(command, count))
        except OSError as err:
            raise DeviceError(f"{self.name}: sending the RDT {COMMANDS.get(command, command)} command failed: "
                              f"{err.strerror or err}") from err

    def set_box_bias(self) -> None:
        """The box's own tare (RDT set-bias): its records read zero at the current load from
        now on.  The host bias of :meth:`tare` is independent of it."""
        self._send(CMD_SET_BIAS)

    # --- cyclic ---------------------------------------------------------------------
    # request() / collect() / pending: ReadOnRequest (the box streams by itself; collect()
    # takes the newest record then).
    def _newest(self) -> bytes | None:
        """The newest datagram waiting, or None; the others are counted as skipped."""
        newest = None
        while True:
            try:
                data = self._sock.recv(64)
            except (BlockingIOError, InterruptedError):
                return newest
            except OSError as err:  # ICMP port unreachable: nobody listens there
                self.stats.count(f"socket: {err.strerror or err}")
                return newest
            if newest is not None:
                self.skipped += 1
            newest = data

    def _wait(self, timeout_s: float) -> bytes | None:
        data = self._newest()
        deadline = time.monotonic() + timeout_s
        while data is None:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self._sock], [], [], left)[0]:
                return self._newest()
            data = self._newest()
        return data

    def read(self) -> FTSample:
        """The newest record as a sample; stale (the last good wrench) when none came in time."""
        if self._sock is None:
            raise DeviceError(f"{self.name} is not connected")
        self.stats.requests += 1
        data = self._wait(self.config.reply_timeout_s)
        now = self.clock_ns()
        gauges, wrench, status = self._last
        if data is None:
            self.stats.stale += 1
            self.stats.count("timeout")
            return FTSample(now, gauges.copy(), wrench.copy(), status, (), True)
        try:
            rdt, _, status, counts = decode_record(data)
        except ProtocolError as err:
            self.stats.bad_frames += 1
            self.stats.stale += 1
            self.stats.count(str(err))
            return FTSample(now, gauges.copy(), wrench.copy(), status, (), True)
        if self._last_rdt is not None and rdt - self._last_rdt > 1 + self.skipped:
            self.lost += rdt - self._last_rdt - 1
        self._last_rdt = rdt
        self.stats.good += 1
        flags = ("error",) if status & STATUS_ERROR else ()
        if status:
            self.stats.status_errors += 1
        gauges = np.array(counts, dtype=np.float64)
        wrench = self.calibration.gauges_to_wrench(gauges, self._bias)
        if not flags:
            self._last = (gauges, wrench, status)
        return FTSample(now, gauges, wrench, status, flags, False)



class SimNetFT:
    """A simulated Net F/T box on a UDP socket (``host``, ``port``; port 0: one the OS picks,
    :attr:`address`).  After a start command from a host it streams one record every
    ``period_s`` to that host from its own thread, ``wrench_source()`` -> (6,) N, N m
    converted with the counts per unit, until a stop command or ``sample_count`` records;
    the set-bias command subtracts the current wrench from what follows (the box's own tare).
    ``start()`` / ``close()``, or a context manager."""

    def __init__(self, wrench_source: Callable[[], np.ndarray] | None = None, host: str = "127.0.0.1", port: int = 0,
                 period_s: float = 0.001, counts_per_force: int = 1_000_000, counts_per_torque: int = 1_000_000,
                 status_source: Callable[[], int] | None = None):
        self.wrench_source = wrench_source or (lambda: np.zeros(6))
        self.status_source = status_source or (lambda: 0)
        self.period_s = period_s
        self._scale = np.array([counts_per_force] * 3 + [counts_per_torque] * 3, dtype=np.float64)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((host, port))
        self.address = self._sock.getsockname()
        self._peer = None
        self._left = 0  # records still to send (-1: without end)
        self._bias = np.zeros(6)
        self.rdt_sequence = self.ft_sequence = 0
        self.sent: list[tuple[int, tuple[int, ...]]] = []  # (rdt_sequence, counts) of every record sent
        self.commands: list[int] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def pause(self) -> None:
        """Stop streaming, as a stop command would (a box that stops answering)."""
        self._left = 0

    def counts(self) -> tuple[int, ...]:
        w = np.asarray(self.wrench_source(), dtype=np.float64) - self._bias
        return tuple(int(c) for c in np.clip(np.round(w * self._scale), -2**31, 2**31 - 1))

    def start(self) -> "SimNetFT":
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="sim-netft", daemon=True)
            self._thread.start()
        return self

    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            timeout = max(0.0, next_t - time.monotonic()) if self._left else 0.05
            if select.select([self._sock], [], [], timeout)[0]:
                self._command()
                continue
            if self._left and time.monotonic() >= next_t:
                self._record()
                next_t += self.period_s
                if next_t < time.monotonic() - 10 * self.period_s:  # fell behind (a busy host): no burst
                    next_t = time.monotonic()

    def _command(self) -> None:
        try:
            data, peer = self._sock.recvfrom(64)
            command, count = decode_request(data)
        except (OSError, ProtocolError):
            return  # the box ignores what is not a request
        self.commands.append(command)
        if command in (CMD_START_RT, CMD_START_BUFFERED):
            self._peer, self._left = peer, count or -1
        elif command == CMD_STOP:
            self._left = 0
        elif command == CMD_SET_BIAS:
            self._bias = np.asarray(self.wrench_source(), dtype=np.float64)

    def _record(self) -> None:
        counts = self.counts()
        self.rdt_sequence += 1
        self.ft_sequence += 1
        try:
            self._sock.sendto(encode_record(self.rdt_sequence, self.ft_sequence, self.status_source(), counts),
                              self._peer)
        except OSError:
            return
        self.sent.append((self.rdt_sequence, counts))
        if self._left > 0:
            self._left -= 1

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        self._sock.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()
        return False


__all__ = ["CMD_SET_BIAS", "CMD_START_RT", "CMD_STOP", "NetFTConfig", "NetFTDriver", "RDT_PORT", "SimNetFT",
           "decode_record", "decode_request", "encode_record", "encode_request"]
