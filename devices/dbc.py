"""The DBC files: the protocols' specification, loaded by cantools.

The 1 kHz path never calls cantools (tens of microseconds per message); it uses the
``struct`` codecs in :mod:`.ati` and :mod:`.haptic`, which the tests check frame for frame
against these databases.  cantools is imported here only, on first use.
"""

from __future__ import annotations

import functools
import logging
from pathlib import Path

from forcelfd.errors import ConfigError

DBC_DIR = Path(__file__).resolve().parent
DBC_FILES = {"ati_ft": DBC_DIR / "ati_ft.dbc", "haptic": DBC_DIR / "haptic.dbc"}


@functools.lru_cache(maxsize=None)
def load(name: str):
    """cantools Database of ``"ati_ft"`` or ``"haptic"`` (strict: overlapping signals fail)."""
    import cantools

    if name not in DBC_FILES:
        raise ConfigError(f"no DBC named {name!r}; choose from {', '.join(DBC_FILES)}")
    # NETCANOEM answers on the request's own ID, so the ATI file repeats IDs on purpose
    # (request and reply are separate messages by name); cantools warns about each one.
    log = logging.getLogger("cantools.database.can.database")
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        return cantools.database.load_file(str(DBC_FILES[name]), strict=True)
    finally:
        log.setLevel(level)


def message(name: str, message_name: str):
    """One cantools Message of a DBC, by name."""
    return load(name).get_message_by_name(message_name)
