"""Session files cut short, as a recording killed early leaves them (test_export, test_train)."""

from __future__ import annotations

import warnings
from pathlib import Path

from forcelfd.session import SessionReader


def cut_before_first_record(src: Path, dst: Path) -> Path:
    """``dst``: the shortest prefix of the session ``src``, in 64-byte steps, that reads (header
    and metadata whole) with no record: killed before its first chunk closed."""
    data = Path(src).read_bytes()
    for n in range(64, len(data), 64):
        dst.write_bytes(data[:n])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                records = len(SessionReader(dst).records)
            except Exception:  # noqa: BLE001 - the header not yet whole
                continue
        if records == 0:
            return dst
        break
    raise AssertionError(f"no cut of {src} reads with zero records")
