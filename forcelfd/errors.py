"""One exception hierarchy for the whole toolkit.

Every error a user can cause (bad arguments, bad files, bad frames, a device that
stops answering) derives from :class:`ForceLfdError` and also from the standard
library type that fits, so callers may catch either.  The CLI turns these into one
line on stderr and a non-zero exit code; anything else is an internal error and
keeps its traceback.

Foreign errors (python-can, mcap, hmmlearn, json, ...) are wrapped with
``raise ... from err`` so the cause stays visible to developers.
"""

from __future__ import annotations

import math
import numbers


class ForceLfdError(Exception):
    """Base of every forcelfd error.  ``exit_code`` is what the CLI returns."""

    exit_code = 1


class ConfigError(ForceLfdError, ValueError):
    """A configuration value or command-line argument is invalid."""

    exit_code = 2


class DesignError(ForceLfdError, ValueError):
    """A filter or model cannot be built with the requested specification
    (for example CLS bounds that no filter of that order can meet)."""

    exit_code = 2


class IdentificationError(ForceLfdError, ValueError):
    """Payload identification is ill-posed: the samples do not excite the parameters."""


class ModelError(ForceLfdError, RuntimeError):
    """A robot or world model cannot be found or built."""


class NotFittedError(ForceLfdError, AttributeError):
    """A learner was used before ``fit()``."""


class DeviceError(ForceLfdError, IOError):
    """A device or bus failed (could not connect, bus off, error frames)."""


class DeviceTimeoutError(DeviceError, TimeoutError):
    """A device did not answer in time; its data is stale."""


class ProtocolError(DeviceError):
    """A frame does not follow the protocol (wrong ID, DLC, pairing or payload)."""


class SafetyError(ForceLfdError, RuntimeError):
    """The safety supervisor stopped the loop."""


class SessionError(ForceLfdError, IOError):
    """A session file is missing, corrupt, truncated or of an unknown version."""


class PolicyError(ForceLfdError, ValueError):
    """A policy file is corrupt, truncated or incompatible."""


class DataError(ForceLfdError, ValueError):
    """Input data is unusable: NaN or inf, wrong shape, too few samples."""


class ForceLfdWarning(UserWarning):
    """Something runs, but probably not as meant (the command prints it as one line)."""


__all__ = [
    "ForceLfdWarning",
    "ForceLfdError",
    "ConfigError",
    "DesignError",
    "IdentificationError",
    "ModelError",
    "NotFittedError",
    "DeviceError",
    "DeviceTimeoutError",
    "ProtocolError",
    "SafetyError",
    "SessionError",
    "PolicyError",
    "DataError",
]


def check_number(value, what: str, minimum: float = 0.0, strict: bool = True, unit: str = "") -> float:
    """``value`` as a float if it is a finite real number above ``minimum`` (at least it when
    not ``strict``), else a :class:`ConfigError` naming ``what``.  Booleans are refused: a
    ``True`` given for a duration or a gain is a mistake, not the number 1.  The one check
    the configuration classes share (``TeleopConfig``, ``RenderConfig``, ``SafetyConfig``,
    ``ReplayConfig``, ...)."""
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)
    if ok:
        ok = value > minimum if strict else value >= minimum
    if not ok:
        of = f" of {unit}" if unit else ""
        raise ConfigError(f"{what} must be a finite number{of} {'>' if strict else '>='} {minimum:g}, got {value!r}")
    return float(value)
