"""Force rendering: the external wrist wrench -> the wrench the haptic device applies to the hand.

The teacher holds the handle as if holding the tool, so the device renders the wrench the
environment applies to the payload, ``wrench_ext`` (docs/architecture.md), rotated from the
sensor frame into the device's base frame.  The torque is rendered as the same vector (no
lever-arm shift): the handle point stands for the sensor origin, as the teleop mapping maps
one to the other.  Per cycle, in this order:

1. rotate: ``F_dev = R_device_sensor @ F_s``, ``T_dev = R_device_sensor @ T_s``;
2. scale by ``force_scale`` / ``torque_scale``;
3. clamp each 3-vector's norm to ``max_force_n`` / ``max_torque_nm``, keeping its direction;
4. multiply by the engage ramp, which rises linearly from 0 to 1 over ``ramp_s`` after
   the clutch engages (CHAI3D ramps forces in the same way when a tool starts, so the
   handle does not kick the teacher's hand);
5. rate-limit the change from the previous output: the norm of each 3-vector's change per
   cycle is at most ``max_force_rate_n_s * dt_s`` (``max_torque_rate_nm_s * dt_s``).

The output is exactly zero, at once and without rate limit, when the data is stale, the
supervisor says so, or the clutch is released; the ramp then starts again on re-engage.
Steps 4 and 5 move along segments between points inside the clamp balls, so the output
never leaves them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import ConfigError


@dataclass(frozen=True)
class RenderConfig:
    """``force_scale`` / ``torque_scale``: device N per sensed N (N m per N m).
    ``max_force_n`` / ``max_torque_nm``: the device's continuous limits (a Force Dimension
    delta.6 gives about 20 N and 0.15 N m; the defaults stay inside them).
    ``max_force_rate_n_s`` / ``max_torque_rate_nm_s``: largest change per second.
    ``ramp_s``: engage ramp duration (0 = no ramp).  ``dt_s``: cycle period."""

    force_scale: float = 1.0
    torque_scale: float = 1.0
    max_force_n: float = 12.0
    max_torque_nm: float = 0.15
    max_force_rate_n_s: float = 500.0
    max_torque_rate_nm_s: float = 10.0
    ramp_s: float = 0.5
    dt_s: float = 0.001

    def __post_init__(self):
        for name in ("force_scale", "torque_scale", "max_force_n", "max_torque_nm", "ramp_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"RenderConfig.{name} must be a finite number >= 0, got {v!r}")
        for name in ("max_force_rate_n_s", "max_torque_rate_nm_s", "dt_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"RenderConfig.{name} must be a finite number > 0, got {v!r}")


class ForceRenderer:
    """Stateful renderer; call :meth:`render` once per cycle."""

    def __init__(self, config: RenderConfig | None = None):
        self.config = c = RenderConfig() if config is None else config
        self._limits = np.array([c.max_force_n, c.max_torque_nm])
        self._steps = np.array([c.max_force_rate_n_s, c.max_torque_rate_nm_s]) * c.dt_s
        self._scale = np.array([c.force_scale] * 3 + [c.torque_scale] * 3)
        self._ramp_cycles = round(c.ramp_s / c.dt_s)
        self._out = np.zeros(6)
        self._engaged_cycles = 0
        self.clamped = False  # the last output was clamped by a norm limit

    @property
    def output(self) -> np.ndarray:
        """(6,) the last rendered wrench (device frame)."""
        return self._out.copy()

    def reset(self) -> None:
        self._out[:] = 0.0
        self._engaged_cycles = 0
        self.clamped = False

    def render(self, wrench_ext_sensor: np.ndarray, R_device_sensor: np.ndarray, active: bool) -> np.ndarray:
        """(6,) wrench in the device frame [N, N m] for this cycle.

        ``wrench_ext_sensor``: (6,) external wrench, sensor frame.  ``R_device_sensor``:
        (3, 3).  ``active``: clutch engaged and data good (the supervisor's verdict); when
        False the output is zero this very cycle.
        """
        if not active:
            self.reset()
            return self._out.copy()
        w = np.empty(6)
        w[:3] = R_device_sensor @ wrench_ext_sensor[:3]
        w[3:] = R_device_sensor @ wrench_ext_sensor[3:]
        w *= self._scale
        if not np.isfinite(w).all():  # the supervisor should have caught it; never render NaN
            self.reset()
            return self._out.copy()
        self.clamped = False
        for i, sl in enumerate((slice(0, 3), slice(3, 6))):
            n = math.sqrt(float(w[sl] @ w[sl]))
            if n > self._limits[i]:
                w[sl] *= self._limits[i] / n
                self.clamped = True
        self._engaged_cycles += 1
        if self._engaged_cycles <= self._ramp_cycles:
            w *= self._engaged_cycles / self._ramp_cycles
        for i, sl in enumerate((slice(0, 3), slice(3, 6))):
            d = w[sl] - self._out[sl]
            n = math.sqrt(float(d @ d))
            if n > self._steps[i]:
                self._out[sl] += d * (self._steps[i] / n)
            else:
                self._out[sl] = w[sl]
        return self._out.copy()


__all__ = ["ForceRenderer", "RenderConfig"]
