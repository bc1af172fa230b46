"""``forcelfd cutoff FILE``: a payload's vibration frequency from a recorded wrench.

The paper chose its low-pass cutoff as the container's fundamental vibration frequency,
found by tapping the container and reading the spectrum.  FILE is a (T, 6) wrench (or any
(T, D) signal) as ``.npy`` or ``.csv`` (comma-separated, one optional header line), sampled at
``--fs-hz``.  Sessions will feed :func:`forcelfd.filters.estimate_fundamental` the same way.

Examples::

    forcelfd cutoff tap.npy --fs-hz 1000
    forcelfd cutoff tap.csv --fmin 2 --fmax 60 --json
"""

from __future__ import annotations

import os

import numpy as np

from .. import filters
from ..errors import DataError

HELP = "estimate a payload's vibration frequency from a recorded wrench"


def add_arguments(p) -> None:
    p.add_argument("file", help="recorded wrench, (T, 6) samples as .npy or .csv")
    p.add_argument("--fs-hz", "--fs", type=float, default=filters.DEFAULT_FS_HZ, help="sampling rate in Hz (default 1000)")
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
    try:
        if ext == ".npy":
            x = np.load(path, allow_pickle=False)
        elif ext == ".csv":
            x = _load_csv(path)
        else:
            raise DataError(f"cannot read {path}: expected a .npy or .csv file")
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


def _load_csv(path: str) -> np.ndarray:
    try:
        return np.loadtxt(path, delimiter=",", ndmin=2)
    except ValueError:
        return np.loadtxt(path, delimiter=",", ndmin=2, skiprows=1)  # one header line


def run(args) -> int:
    from ..cli import print_json

    x = load_signal(args.file)
    est = filters.estimate_fundamental(x, args.fs_hz, args.fmin, args.fmax, segment_s=args.segment_s)
    out = {k: v for k, v in est.items() if k not in ("psd_freq_hz", "psd")}
    out |= {"file": args.file, "samples": int(x.shape[0]), "fs_hz": args.fs_hz}
    if args.json:
        if args.psd:
            out |= {"psd_freq_hz": est["psd_freq_hz"], "psd": est["psd"]}
        print_json(out)
        return 0
    print(f"{args.file}: {x.shape[0]} samples x {x.shape[1]} channels at {args.fs_hz:g} Hz")
    print(f"fundamental vibration frequency: {est['frequency_hz']:.3f} Hz")
    for c in est["channels"]:
        print(f"  channel {c['channel']}: peak at {c['frequency_hz']:8.3f} Hz, {c['prominence']:10.1f} x the band median")
    print(f"proposed cutoff: {est['proposed_cutoff_hz']:.3f} Hz  (forcelfd filter --cutoff-hz {est['proposed_cutoff_hz']:.2f})")
    return 0
