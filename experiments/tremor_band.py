"""The 7-12 Hz band of a ball-in-box session: how much of the teacher's tremor reaches the
learning signal.

For each session file given, per demonstration: the rms of ``wrench_ext`` (Fx .. Tz, sensor
frame) and of ``dq_cmd`` (q1 .. q6) in 7-12 Hz (the physiological tremor band, which also
holds the mount's 7.5 Hz mode), by a 4th-order Butterworth band-pass run forwards and
backwards (scipy.signal.sosfiltfilt) over the records at 1 kHz; the first 0.5 s of each
demonstration (clutch and filter start) is left out.  Printed: the rms over all demonstrations
pooled.

    forcelfd teleop --demos 4 --seed 0 --out /tmp/s.mcap
    python experiments/tremor_band.py /tmp/s.mcap
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
from scipy import signal

from forcelfd.session import SessionReader
from forcelfd.cli import script_errors

WRENCH = ("Fx", "Fy", "Fz", "Tx", "Ty", "Tz")


def band_rms(x: np.ndarray, fs_hz: float, band_hz=(7.0, 12.0), skip_s: float = 0.5) -> tuple[np.ndarray, int]:
    """(sum of squares per column, sample count) of ``x`` (T, D) in ``band_hz`` after ``skip_s``."""
    sos = signal.butter(4, band_hz, btype="bandpass", fs=fs_hz, output="sos")
    y = signal.sosfiltfilt(sos, x, axis=0)[int(skip_s * fs_hz):]
    return (y**2).sum(axis=0), len(y)


def session_band(path: str, band_hz=(7.0, 12.0)) -> dict:
    """{"wrench_ext": (6,), "dq_cmd": (6,)} rms in the band, pooled over the demonstrations."""
    reader = SessionReader(path)
    sums = {"wrench_ext": np.zeros(6), "dq_cmd": np.zeros(6)}
    n = 0
    for demo in reader.demos:
        t = demo.array("t_ns").ravel()
        fs = 1e9 / np.median(np.diff(t))
        for name in sums:
            s, k = band_rms(demo.array(name), fs, band_hz)
            sums[name] += s
        n += k
    return {name: np.sqrt(s / n) for name, s in sums.items()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("sessions", nargs="+")
    p.add_argument("--band", default="7,12", help="band edges in Hz (default 7,12)")
    args = p.parse_args(argv)
    band = tuple(float(v) for v in args.band.split(","))
    for path in args.sessions:
        r = session_band(path, band)
        w, dq = r["wrench_ext"], r["dq_cmd"]
        print(f"{path}: {band[0]:g}-{band[1]:g} Hz rms")
        print("  wrench_ext  " + "  ".join(f"{n} {v * (1 if i < 3 else 1e3):.4g} {'N' if i < 3 else 'mN m'}"
                                          for i, (n, v) in enumerate(zip(WRENCH, w))))
        print("  dq_cmd      " + "  ".join(f"q{i + 1} {v:.4g}" for i, v in enumerate(dq)) + "  rad/s")
    return 0


if __name__ == "__main__":
    with script_errors("tremor_band"):
        sys.exit(main())
