"""Device contracts shared by hardware drivers and simulated devices.

A device is a class with a typed config dataclass, ``connect()`` / ``disconnect()``,
``is_connected`` and context-manager use.  Hardware and simulation implement the same
classes; simulation happens at the transport (python-can bus) or physics level, never as a
flag inside a driver.  The loop (``forcelfd.loop``) only sees these types.

Conventions: SI units; wrench ``[Fx, Fy, Fz, Tx, Ty, Tz]``; names carry frames; times are
integer nanoseconds of ``time.monotonic_ns()`` (or of the simulated clock).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field

import numpy as np


@dataclass(slots=True)
class FTSample:
    """One force-torque reading.

    ``t_ns``: when the complete reply arrived (host clock).
    ``gauges``: (6,) raw strain gauges as sent by the sensor (int values in a float array).
    ``wrench_sensor``: (6,) N, N m in the sensor frame, host bias (tare) removed.
    ``status``: the device status word; ``flags``: its decoded error names.
    ``stale``: no complete, valid reply arrived in time; ``wrench_sensor`` then repeats the
    last good value and must not be rendered.
    """

    t_ns: int
    gauges: np.ndarray
    wrench_sensor: np.ndarray
    status: int = 0
    flags: tuple[str, ...] = ()
    stale: bool = False

    @property
    def ok(self) -> bool:
        return not self.stale and not self.flags


@dataclass(slots=True)
class HapticState:
    """Handle state of a haptic master, in the device's base frame ``device``.

    ``p_device_handle``: (3,) m.  ``R_device_handle``: (3, 3) rotation.
    ``buttons``: bit mask (bit 0 = clutch/engage button).  ``status``: device status word;
    ``emergency``: an emergency message arrived and has not been cleared.
    """

    t_ns: int
    p_device_handle: np.ndarray
    R_device_handle: np.ndarray
    buttons: int = 0
    status: int = 0
    emergency: bool = False
    stale: bool = False

    @property
    def ok(self) -> bool:
        return not self.stale and not self.emergency


@dataclass(slots=True)
class ArmState:
    """Joint state. ``q``: (6,) rad, ``dq``: (6,) rad/s."""

    t_ns: int
    q: np.ndarray
    dq: np.ndarray
    stale: bool = False


@dataclass(slots=True)
class HandleCommand:
    """A haptic handle's pose and buttons as a teacher (scripted or a person) holds it, in the haptic device's base frame ``device``.

    ``p_device_handle`` (3,) m, ``R_device_handle`` (3, 3), ``buttons`` bit mask (bit 0 =
    clutch); ``t_ns`` of the command.  ``TeleopMapping.step`` reads it directly.
    """

    t_ns: int
    p_device_handle: np.ndarray
    R_device_handle: np.ndarray
    buttons: int


@dataclass
class DeviceStats:
    """Counters every driver keeps (the base class owns them; protocols only decode)."""

    requests: int = 0
    good: int = 0
    stale: int = 0
    bad_frames: int = 0
    unknown_frames: int = 0
    error_frames: int = 0
    status_errors: int = 0
    last_error: str = ""
    by_reason: dict = field(default_factory=dict)

    def count(self, reason: str) -> None:
        self.by_reason[reason] = self.by_reason.get(reason, 0) + 1
        self.last_error = reason


class Device(abc.ABC):
    """Lifecycle shared by every device (as LeRobot's ``Robot`` base does it): :meth:`connect`
    and :meth:`disconnect` are idempotent and call the subclass's ``_connect`` /
    ``_disconnect`` only when the state changes; a device is a context manager and is
    disconnected when it is collected, so a device left connected by an error does not keep
    a bus (or a haptic force) alive."""

    def connect(self) -> None:
        """Connect (a no-op when connected already); raises the driver's DeviceError."""
        if not self.is_connected:
            self._connect()

    def disconnect(self) -> None:
        """Disconnect (a no-op when not connected); a haptic device zeroes its force first."""
        if self.is_connected:
            self._disconnect()

    @abc.abstractmethod
    def _connect(self) -> None: ...

    @abc.abstractmethod
    def _disconnect(self) -> None: ...

    @property
    @abc.abstractmethod
    def is_connected(self) -> bool: ...

    def __enter__(self):
        self.connect()
        return self

    def __exit__(self, *exc):
        self.disconnect()
        return False

    def __del__(self):
        try:
            self.disconnect()
        except Exception:  # noqa: BLE001 - at collection there is nobody left to tell
            pass


class InProcessDevice(Device):
    """A device with no link to open (a simulated arm, a proxy in shared memory): connected
    is a flag."""

    _connected = False

    def _connect(self) -> None:
        self._connected = True

    def _disconnect(self) -> None:
        self._connected = False

    @property
    def is_connected(self) -> bool:
        return self._connected


class FTSensor(Device):
    @abc.abstractmethod
    def read(self) -> FTSample:
        """Poll once and return the sample (``stale`` when no valid reply came in time)."""

    @abc.abstractmethod
    def tare(self, n: int = 100) -> np.ndarray:
        """Average ``n`` readings as the host bias; returns the bias gauges (6,)."""


class HapticDevice(Device):
    @abc.abstractmethod
    def read(self) -> HapticState: ...

    @abc.abstractmethod
    def send_force(self, wrench_device: np.ndarray) -> np.ndarray:
        """Command a wrench (6,) in the device frame; returns what was actually sent after
        the driver's clamping (the device may clamp further and reports it)."""


class Arm(Device):
    @abc.abstractmethod
    def read(self) -> ArmState: ...

    @abc.abstractmethod
    def command(self, q_target: np.ndarray) -> np.ndarray:
        """Command joint positions (6,); returns the target actually commanded after
        clamping to position and velocity limits."""


@dataclass(frozen=True)
class DevicePlugin:
    """A device by name (the registries of :mod:`forcelfd.registry`: ``FT_SENSORS``,
    ``HAPTIC_DEVICES``, ``ARMS``), as the application layer builds it.

    ``open(bus, bus_obj, clock_ns) -> Device``: the driver, not yet connected, on the bus
    ``bus`` ("INTERFACE:CHANNEL"), or on ``bus_obj`` (a python-can bus given to it; None: the
    driver opens ``bus``).  ``simulate(node_bus, clock_ns, **sources) -> node`` (None: no
    simulated device): a simulated device answering on ``node_bus`` with the same frames as
    the hardware, fed by the simulated world through ``sources`` (an F/T sensor:
    ``gauge_source``, ``faults``; a haptic device: ``pose_source``, ``force_sink``, ``faults``).
    A haptic device's ``open`` also takes ``render=`` (the renderer's ``RenderConfig``), whose
    force clamp and rate limit the driver keeps at its output.
    An arm has no CAN bus: ``open(world, None, clock_ns)`` (the simulated arm takes the world);
    a hardware arm takes its address as ``bus=`` (``forcelfd identify --arm-bus``).
    ``describe(device) -> dict``: what a session records of it.
    """

    name: str
    kind: str  # "ft" | "haptic" | "arm"
    open: object
    simulate: object = None
    describe: object = None

    def __post_init__(self):
        if self.kind not in ("ft", "haptic", "arm"):
            raise ValueError(f"DevicePlugin.kind must be ft, haptic or arm, got {self.kind!r}")

    def simulator(self):
        """The simulated node class (``simulate``); ConfigError when the device has none."""
        if self.simulate is None:
            from .errors import ConfigError

            raise ConfigError(f"the {self.kind} device {self.name!r} has no simulated node: give its bus")
        return self.simulate
