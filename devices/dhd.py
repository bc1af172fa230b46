"""A Force Dimension haptic device (omega, delta, sigma, lambda) through forcedimension-core,
the Python bindings of the vendor's DHD SDK: the haptic plug-in ``forcedimension``.

``pip install "forcelfd[forcedimension]"`` installs the bindings; they load the SDK's own
library (``libdrd.so``, which contains DHD), which is **not on PyPI**: it comes with the
device (Force Dimension's SDK download), and ``FDSDK`` names its folder.  Without it
``connect()`` fails in one line saying so.

:class:`DHDHaptic` is a :class:`forcelfd.interfaces.HapticDevice` over USB: ``read()`` is
the handle's position (m) and orientation frame in the device's base frame and its buttons;
``send_force()`` keeps forcelfd's limits at the device's output, as the CAN haptic driver does
(each norm clamped, each norm's change per command bounded), then calls
``dhdSetForceAndTorque``.  Its "bus" names the device: ``usb`` (the first one found) or
``usb:N`` (the SDK's device index N).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from forcelfd.errors import ConfigError, DataError, DeviceError
from forcelfd.interfaces import HapticDevice, HapticState

from .driver_base import ReadOnRequest
from .haptic import clamp_wrench

NOT_INSTALLED = ('the Force Dimension device needs forcedimension-core and the vendor\'s SDK: pip install '
                 '"forcelfd[forcedimension]", then install Force Dimension\'s SDK (libdrd, not on PyPI) and set '
                 'FDSDK to its folder')


@dataclass(frozen=True)
class DHDConfig:
    """``device_index``: the SDK's device index (None: the first device found).
    ``force_limit_n`` / ``torque_limit_nm``: the norms sent never exceed them;
    ``force_step_n`` / ``torque_step_nm``: nor change by more than this from one command to
    the next (None: no step limit); :meth:`for_renderer` takes them from a RenderConfig.
    ``gravity_compensation``: the SDK's own (on by default on every Force Dimension device)."""

    device_index: int | None = None
    force_limit_n: float = 12.0
    torque_limit_nm: float = 0.15
    force_step_n: float | None = 0.5
    torque_step_nm: float | None = 0.01
    gravity_compensation: bool = True

    def __post_init__(self):
        if self.device_index is not None and (not isinstance(self.device_index, int) or self.device_index < 0):
            raise ConfigError(f"DHDConfig.device_index must be an index >= 0 or None, got {self.device_index!r}")
        for name in ("force_limit_n", "torque_limit_nm", "force_step_n", "torque_step_nm"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ConfigError(f"DHDConfig.{name} must be a positive number, got {v!r}")

    @classmethod
    def for_renderer(cls, render, **kwargs) -> "DHDConfig":
        """The limits of a :class:`forcelfd.rendering.RenderConfig` (clamps, rates times its period)."""
        return cls(force_limit_n=render.max_force_n, torque_limit_nm=render.max_torque_nm,
                   force_step_n=render.max_force_rate_n_s * render.dt_s,
                   torque_step_nm=render.max_torque_rate_nm_s * render.dt_s, **kwargs)

    @classmethod
    def parse(cls, link: str, **kwargs) -> "DHDConfig":
        """``"usb"`` (the first device) or ``"usb:N"`` (the SDK's device index N)."""
        kind, _, index = str(link).partition(":")
        if kind != "usb" or (index and not index.isdigit()):
            raise ConfigError(f"a Force Dimension device is usb or usb:INDEX, got {link!r}")
        return cls(device_index=int(index) if index else None, **kwargs)


def limit_wrench_step(wrench, previous, force_step_n: float | None, torque_step_nm: float | None) -> list[float]:
    """``wrench`` (6,) held within a step of ``previous`` (6,): where a 3-vector moved by more
    than its step, it moves from ``previous`` towards ``wrench`` by exactly the step (None: no
    limit).  Both inside a norm limit: so is the result (the limit's ball is convex)."""
    out = [float(x) for x in wrench]
    for lo, step in ((0, force_step_n), (3, torque_step_nm)):
        p, w = previous[lo:lo + 3], out[lo:lo + 3]
        d = math.dist(w, p)
        if step is not None and d > step:
            k = step / d
            out[lo:lo + 3] = [a + k * (b - a) for a, b in zip(p, w)]
    return out


def load_sdk():
    """forcedimension_core's ``dhd`` module; ConfigError (one line) when the bindings or the
    vendor's library are not installed."""
    import contextlib
    import io

    said = io.StringIO()  # the bindings write "Could not find libdrd" to stderr: the error says it once
    try:
        with contextlib.redirect_stderr(said):
            from forcedimension_core import dhd
    except ImportError as err:  # the bindings missing, or their libdrd not found
        raise ConfigError(NOT_INSTALLED) from err
    return dhd


class DHDHaptic(ReadOnRequest, HapticDevice):
    """A Force Dimension device through the DHD SDK; see the module docstring.
    ``clock_ns``: the states' times (default ``time.monotonic_ns``)."""

    def __init__(self, config: DHDConfig = DHDConfig(), clock_ns: Callable[[], int] | None = None):
        self.config = config
        self.clock_ns = clock_ns or time.monotonic_ns
        self.name = "Force Dimension device" + ("" if config.device_index is None else f" {config.device_index}")
        self._dhd = None
        self._id = -1
        self._sent = [0.0] * 6
        self._last = (np.zeros(3), np.eye(3), 0)
        self.system_name = ""
        self.errors = 0
        self._requested = False

    @property
    def is_connected(self) -> bool:
        return self._dhd is not None

    def _connect(self) -> None:
        dhd = load_sdk()
        c = self.config
        dev = dhd.open() if c.device_index is None else dhd.openID(c.device_index)
        if dev < 0:
            raise DeviceError(f"{self.name}: the DHD SDK opened no device ({dhd.errorGetLastStr()}); check the USB "
                              "cable, the power and the udev rules of Force Dimension's SDK")
        self._dhd, self._id = dhd, dev
        self.system_name = dhd.getSystemName(dev) or ""
        dhd.setGravityCompensation(c.gravity_compensation, dev)
        dhd.enableForce(True, dev)
        self._sent = [0.0] * 6

    def _disconnect(self) -> None:
        dhd, self._dhd = self._dhd, None
        self._requested = False
        try:
            dhd.setForceAndTorque([0.0] * 3, [0.0] * 3, self._id)
            dhd.enableForce(False, self._id)
        finally:
            dhd.close(self._id)
            self._id = -1

    def _require(self):
        if self._dhd is None:
            raise DeviceError(f"{self.name} is not connected")
        return self._dhd

    # request() / collect() / pending: ReadOnRequest (the SDK answers at once).
    def read(self) -> HapticState:
        """The handle now; stale (the last good pose) when the SDK reports an error."""
        dhd = self._require()
        p, R = [0.0] * 3, [[0.0] * 3 for _ in range(3)]
        rc = dhd.getPositionAndOrientationFrame(p, R, self._id)
        if rc < 0:  # a device without a wrist (delta.3, novint falcon): position only
            rc, R = dhd.getPosition(p, self._id), [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
        buttons = dhd.getButtonMask(self._id)
        now = self.clock_ns()
        if rc < 0 or buttons < 0:
            self.errors += 1
            p0, R0, b0 = self._last
            return HapticState(now, p0.copy(), R0.copy(), b0, stale=True)
        self._last = (np.array(p), np.array(R), int(buttons))
        return HapticState(now, self._last[0].copy(), self._last[1].copy(), int(buttons))

    def send_force(self, wrench_device: np.ndarray) -> np.ndarray:
        """Command a wrench (6,) N, N m in the device frame; returns what was sent: each norm
        clamped to its limit and moved from the last command sent by at most its step."""
        dhd = self._require()
        w = np.asarray(wrench_device, dtype=np.float64)
        if w.shape != (6,) or not np.all(np.isfinite(w)):
            raise DataError(f"send_force needs a finite (6,) wrench [Fx, Fy, Fz, Tx, Ty, Tz], got shape {w.shape}")
        c = self.config
        clamped, _ = clamp_wrench(w, c.force_limit_n, c.torque_limit_nm)
        sent = limit_wrench_step(clamped, self._sent, c.force_step_n, c.torque_step_nm)
        if dhd.setForceAndTorque(sent[:3], sent[3:], self._id) < 0:
            self.errors += 1
            return np.array(self._sent)
        self._sent = sent
        return np.array(sent)


__all__ = ["DHDConfig", "DHDHaptic", "NOT_INSTALLED", "limit_wrench_step", "load_sdk"]
