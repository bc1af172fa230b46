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

import threading
from pathlib import Path

import can

from forcelfd.errors import ConfigError

from .bus import BusConfig, open_bus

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
