"""Traffic capture with python-can's own loggers (BLF or ASC), off the caller's thread.

A :class:`Capture` opens its own bus instance on the channel (a virtual bus instance, or a
second SocketCAN socket, sees every frame the others send), and a reader thread hands each
frame to ``can.Logger`` (a python-can Listener: ``BLFWriter`` or ``ASCWriter`` by suffix).
The 1 kHz thread never touches the file.  The files open in ``python -m can.player``,
``can.LogReader``, Vector CANalyzer/CANoe (both formats) and most CAN tools.

Why our own reader thread instead of ``can.Notifier``: on ``stop()`` the notifier leaves the
frames still queued on its bus; a capture must drain them, so stop() reads until the bus is
empty before the writer is closed.
"""

from __future__ import annotations

import collections
import threading
from pathlib import Path

import can

from forcelfd.errors import ConfigError

from .bus import BusConfig, WrappedBus, open_bus

SUFFIXES = (".blf", ".asc")
_DRAIN_LIMIT = 1_000_000


class Capture:
    """Log every frame on a bus to ``path`` (``.blf`` or ``.asc``) from a background thread.

    ``bus_config``: the bus to listen on (opened here, closed at stop()); or pass an
    already open ``bus`` that only the capture reads.  Use as a context manager or call
    ``start()`` / ``stop()``; ``frames`` counts what was written.
    """

    def __init__(self, path, bus_config: BusConfig | str | None = None, bus: can.BusABC | None = None):
        self.path = Path(path)
        if self.path.suffix.lower() not in SUFFIXES:
            raise ConfigError(f"capture file {self.path.name!r} must end in .blf or .asc (python-can's BLF or ASC logger)")
        if (bus is None) == (bus_config is None):
            raise ConfigError("give the capture either a bus_config or an open bus, not both")
        if isinstance(bus_config, str):
            bus_config = BusConfig.parse(bus_config)
        self._bus_config = bus_config
        self._bus = bus
        self._own_bus = bus is None
        self._writer = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.frames = 0

    def start(self) -> "Capture":
        if self._thread is not None:
            return self
        if self._own_bus:
            self._bus = open_bus(self._bus_config)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = can.Logger(str(self.path))
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="can-capture", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self._bus.recv(0.02)
            if msg is not None:
                self._write(msg)
        # Drain what is already queued (bounded, should the bus never fall silent).
        for _ in range(_DRAIN_LIMIT):
            msg = self._bus.recv(0)
            if msg is None:
                return
            self._write(msg)

    def _write(self, msg: can.Message) -> None:
        self._writer.on_message_received(msg)
        self.frames += 1

    def stop(self) -> int:
        """Drain the bus, close the file; returns the number of frames written."""
        if self._thread is None:
            return self.frames
        self._stop.set()
        self._thread.join()
        self._thread = None
        self._writer.stop()
        if self._own_bus:
            self._bus.shutdown()
        return self.frames

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()
        return False


# --------------------------------------------------------------------------- session capture


class TapBus(WrappedBus):
    """``bus`` as it is, keeping each frame the driver sends or receives on it, stamped with the
    session's clock (``sink.clock_ns()``) while ``sink.recording``.

    What a capture on the host's own interface sees (both directions), on the loop's time base,
    for every kind of bus (a serviced virtual bus, a UDP link between processes, hardware). The
    1 kHz thread pays one tuple appended to a deque per frame; the file is written elsewhere
    (:class:`SessionCapture`).  ``shutdown()`` closes ``bus`` only if ``own_bus``.
    """

    def __init__(self, bus: can.BusABC, sink: "SessionCapture", name: str, own_bus: bool = False):
        self._sink, self._name = sink, name
        self.channel_info = f"tap {getattr(bus, 'channel_info', '')}"
        super().__init__(bus, own_bus)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._bus.send(msg, timeout)
        sink = self._sink
        if sink.recording:
            sink.keep(self._name, msg, False)

    def _recv_internal(self, timeout):  # BusABC's contract; recv() below is what runs
        return self._bus.recv(timeout), False

    def recv(self, timeout: float | None = None) -> can.Message | None:
        msg = self._bus.recv(timeout)
        if msg is not None and self._sink.recording:
            self._sink.keep(self._name, msg, True)
        return msg


class _Unclosed:
    """A file that the writer's ``stop()`` flushes but leaves open: ``OutputFile.commit``
    renames it, then closes it."""

    def __init__(self, file):
        self._file = file

    def __getattr__(self, name):
        return getattr(self._file, name)

    def close(self) -> None:
        self._file.flush()


class SessionCapture:
    """``folder/NAME.blf`` per tapped bus (python-can's ``BLFWriter``), every frame stamped with
    the session's clock when the driver sent it or took it from the bus: its ``timestamp`` is
    ``(clock_ns() + offset_ns) / 1e9``.  ``offset_ns``: 0 for the simulated clock (the session's
    ``t_ns`` in seconds, from 0); on the wall clock the session's recorded ``epoch_ns -
    monotonic_ns`` (``forcelfd.clock.wall_reference``), so the file holds dates, as BLF expects
    (its header keeps the start as a date: python-can stores anything before 1990 as no date and
    reads the times back from 0), and ``timestamp * 1e9 - offset_ns`` is the session's ``t_ns``.
    Received frames are marked ``is_rx``; ``channel`` is the bus's number in the order tapped,
    from 1 (BLF's channels); each file replays onto one bus.

    ``threaded``: a thread writes the files (the wall clock: the 1 kHz thread never touches
    them); else :meth:`keep` writes a batch of ``INLINE_BATCH`` frames itself (the simulated
    clock, which has no deadline: no thread, the same files for the same seed).  Frames are
    kept from :meth:`start` to :meth:`stop`.  Each file is written as ``NAME.blf.part`` and
    renamed when closed (:class:`forcelfd.session.OutputFile`: none is replaced unless
    ``overwrite``).
    """

    INLINE_BATCH = 1024

    def __init__(self, folder, clock_ns, threaded: bool, overwrite: bool = False, offset_ns: int = 0):
        self.folder, self.clock_ns, self.threaded, self.overwrite = Path(folder), clock_ns, threaded, overwrite
        self.offset_ns = int(offset_ns)
        self.recording = False
        self.frames: dict[str, int] = {}
        self._names: list[str] = []
        self._q: collections.deque = collections.deque()
        self._outs: dict = {}
        self._writers: dict = {}
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    def tap(self, name: str, bus: can.BusABC, own_bus: bool = False) -> TapBus:
        """``bus`` wrapped so that what passes is kept as ``folder/name.blf``."""
        if name in self._names:
            raise ConfigError(f"a capture of bus {name!r} exists already")
        from forcelfd.session import OutputFile

        # reserved now: a file in the way fails before the session runs
        self._outs[name] = OutputFile(self.folder / f"{name}.blf", overwrite=self.overwrite)
        self._names.append(name)
        self.frames[name] = 0
        return TapBus(bus, self, name, own_bus=own_bus)

    def keep(self, name: str, msg: can.Message, rx: bool) -> None:
        """(the 1 kHz thread) One frame, copied: the driver may reuse its message objects."""
        self._q.append((name, self.clock_ns(), msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame,
                        msg.is_error_frame, msg.dlc, bytes(msg.data), rx))
        if not self.threaded and len(self._q) >= self.INLINE_BATCH:
            self._write_pending()

    def start(self) -> "SessionCapture":
        """Start keeping frames (the files were reserved by :meth:`tap`)."""
        if self.recording or self._writers:
            return self
        for name in self._names:
            self._writers[name] = can.BLFWriter(_Unclosed(self._outs[name].file))
        if self.threaded:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="can-session-capture", daemon=True)
            self._thread.start()
        self.recording = True
        return self

    def _run(self) -> None:
        while not self._stop.wait(0.02):
            self._write_pending()
        self._write_pending()

    def _write_pending(self) -> None:
        q, channels, offset = self._q, {n: i + 1 for i, n in enumerate(self._names)}, self.offset_ns
        while q:
            name, t_ns, aid, ext, remote, err, dlc, data, rx = q.popleft()
            msg = can.Message(timestamp=(t_ns + offset) / 1e9, arbitration_id=aid, is_extended_id=ext, is_remote_frame=remote,
                              is_error_frame=err, dlc=dlc, data=data, is_rx=rx, channel=channels[name])
            self._writers[name].on_message_received(msg)
            self.frames[name] += 1

    def stop(self) -> dict:
        """Write what is kept, close and rename the files; returns frames per bus.  Never
        started: the reserved files are removed."""
        if not self.recording:
            if not self._writers:
                for out in self._outs.values():
                    out.discard()
            return dict(self.frames)
        self.recording = False
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self._thread = None
        self._write_pending()
        for name, w in self._writers.items():
            w.stop()  # BLF's header is rewritten at the end: the file must still be open
            self._outs[name].commit()
        return dict(self.frames)

    def paths(self) -> dict[str, Path]:
        return {n: self.folder / f"{n}.blf" for n in self._names}
