"""``forcelfd cutoff FILE``: a payload's vibration frequency from a recorded wrench.

The paper chose its low-pass cutoff as the container's fundamental vibration frequency,
found by tapping the container and reading the spectrum.  FILE is a (T, 6) wrench (or any
(T, D) signal) as ``.npy`` or ``.csv`` (comma-separated, one optional header line), sampled at
``--fs-hz`` (default 1000), or a session (``.mcap``, ``forcelfd teleop``): its ``--signal``
(default ``wrench_raw``, the sensor's wrench before the low-pass), of every record or of one
``--demo``, at the session's own cycle rate (``--fs-hz`` must agree with it when given).

Examples::

    forcelfd cutoff tap.npy --fs-hz 1000
    forcelfd cutoff tap.csv --fmin 2 --fmax 60 --json
    forcelfd cutoff sessions/tap.mcap --demo 0
"""

from __future__ import annotations

import os

import numpy as np

from .. import filters
from ..errors import ConfigError, DataError

HELP = "estimate a payload's vibration frequency from a recorded wrench"
SESSION_SIGNALS = ("wrench_raw", "wrench_filtered", "wrench_ext")


def add_arguments(p) -> None:
    p.add_argument("file", help="recorded wrench, (T, 6) samples as .npy or .csv, or a session (.mcap)")
    p.add_argument("--fs-hz", "--fs", type=float, default=None,
                   help="sampling rate in Hz (default 1000; a session's: its cycle rate)")
    p.add_argument("--signal", choices=SESSION_SIGNALS, default="wrench_raw",
                   help="a session's wrench field (default wrench_raw: before the low-pass)")
    p.add_argument("--demo", type=int, default=None, help="a session's demonstration only (default: every record)")
    p.add_argument("--fmin", type=float, default=1.0, help="lowest frequency searched, Hz (default 1: below is motion)")
    p.add_argument("--fmax", type=float, default=None, help="highest frequency searched, Hz (default Nyquist)")
    p.add_argument("--segment-s", type=float, default=4.0, help="Welch segment length in s (default 4)")
    p.add_argument("--psd", action="store_true", help="with --json, also print the PSD (frequencies and values)")


def load_signal(path: str) -> np.ndarray:
    """(T, D) float64 samples from a .npy or .csv file; DataError with one line otherwise."""
    if not os.path.exists(path):
        raise DataError(f"cannot read {path}: no such file")
    if not os.path.isfile(path):
        raise DataError(f"cannot read {path}: not a regular file (a .npy or .csv file is needed)")
    ext = os.path.splitext(path)[1].lower()
    if ext not in (".npy", ".csv"):
        raise DataError(f"cannot read {path}: expected a .npy or .csv file, or a session (.mcap)")
    try:
        if ext == ".npy":
            x = np.load(path, allow_pickle=False)
        else:
            x = _load_csv(path)
    except (ValueError, OSError, EOFError) as err:
        raise DataError(f"cannot read {path}: {err}") from err
    x = np.asarray(x)
    if x.dtype.kind not in "fiu":
        raise DataError(f"{path} holds {x.dtype} data, not numbers")
    x = x.astype(np.float64)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2:
        raise DataError(f"{path} holds an array of shape {x.shape}; expected (T, 6) samples")
    return x


def load_session_signal(path: str, signal: str = "wrench_raw", demo: int | None = None) -> tuple[np.ndarray, float]:
    """((T, 6) samples, rate in Hz) of a session's ``signal``: every record, or demonstration
    ``demo``'s.  SessionError / DataError with one line."""
    from ..session import SessionReader, field_array

    reader = SessionReader(path)
    if demo is None:
        records = reader.records
    else:
        found = [d for d in reader.demos if d.index == demo]
        if not found:
            raise DataError(f"{path} has no demonstration {demo} (it has {len(reader.demos)})")
        records = found[0].records
    period_ns = int((reader.metadata.get("clock") or {}).get("period_ns") or 0)
    if period_ns <= 0:
        raise DataError(f"{path} does not say its cycle period (metadata clock.period_ns); export the "
                        "signal (forcelfd export) and give --fs-hz")
    return field_array(records, signal), 1e9 / period_ns  # skipped cycles are not filled in


def _load_csv(path: str) -> np.ndarray:
    try:
        return np.loadtxt(path, delimiter=",", ndmin=2)
    except ValueError:
        return np.loadtxt(path, delimiter=",", ndmin=2, skiprows=1)  # one header line


def run(args) -> int:
    from ..cli import print_json

    session = os.path.splitext(args.file)[1].lower() == ".mcap"
    if not session and args.demo is not None:
        raise ConfigError("--demo picks a session's demonstration: give a .mcap file")
    if session:
        x, fs = load_session_signal(args.file, args.signal, args.demo)
        if args.fs_hz is not None and abs(args.fs_hz - fs) > 1e-9 * fs:
            raise ConfigError(f"{args.file} was recorded at {fs:g} Hz, not {args.fs_hz:g}: drop --fs-hz")
    else:
        x, fs = load_signal(args.file), filters.DEFAULT_FS_HZ if args.fs_hz is None else args.fs_hz
    est = filters.estimate_fundamental(x, fs, args.fmin, args.fmax, segment_s=args.segment_s)
    out = {k: v for k, v in est.items() if k not in ("psd_freq_hz", "psd")}
    out |= {"file": args.file, "samples": int(x.shape[0]), "fs_hz": fs}
    if session:
        out |= {"signal": args.signal, "demo": args.demo}
    if args.json:
        if args.psd:
            out |= {"psd_freq_hz": est["psd_freq_hz"], "psd": est["psd"]}
        print_json(out)
        return 0
    print(f"{args.file}: {x.shape[0]} samples x {x.shape[1]} channels at {fs:g} Hz")
    print(f"fundamental vibration frequency: {est['frequency_hz']:.3f} Hz")
    for c in est["channels"]:
        print(f"  channel {c['channel']}: peak at {c['frequency_hz']:8.3f} Hz, {c['prominence']:10.1f} x the band median")
    print(f"proposed cutoff: {est['proposed_cutoff_hz']:.3f} Hz  (forcelfd filter --cutoff-hz {est['proposed_cutoff_hz']:.2f})")
    return 0
