"""``forcelfd filter``: design a CLS low-pass FIR and print its measured figures.

Examples::

    forcelfd filter                                   # the paper's design: order 75, 7.5 Hz, 1 kHz
    forcelfd filter --json                            # the same, one JSON object with the taps
    forcelfd filter --order 75 --cutoff-hz 7.5 --fs-hz 1000 --dp 0.01 --ds 0.01 --at 2,5,7.5,15,30,50
    forcelfd filter --plot docs/img/filter_response.png
"""

from __future__ import annotations

import argparse

from .. import filters
from ..errors import ConfigError, DesignError

HELP = "design a CLS low-pass FIR filter and print its measured figures"


def _freq_list(text: str) -> list[float]:
    try:
        return [float(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated frequencies in Hz, got {text!r}") from None


def add_arguments(p) -> None:
    p.add_argument("--order", type=int, default=filters.DEFAULT_ORDER, help="filter order; taps = order + 1 (default 75)")
    p.add_argument("--cutoff-hz", type=float, default=filters.DEFAULT_CUTOFF_HZ, help="cutoff in Hz (default 7.5)")
    p.add_argument("--fs-hz", "--fs", type=float, default=filters.DEFAULT_FS_HZ, help="sampling rate in Hz (default 1000)")
    p.add_argument("--dp", type=float, default=filters.DEFAULT_DP, help="passband deviation from 1 (default 0.01)")
    p.add_argument("--ds", type=float, default=filters.DEFAULT_DS, help="stopband deviation from 0 (default 0.01)")
    p.add_argument("--at", type=_freq_list, default=[2.0, 5.0, 7.5, 15.0, 30.0, 50.0], metavar="F1,F2,...",
                   help="frequencies (Hz) to report the attenuation at (default 2,5,7.5,15,30,50)")
    p.add_argument("--taps", action="store_true", help="also print the taps (always included with --json)")
    p.add_argument("--plot", metavar="PNG", help="write the magnitude response to this PNG file")


def run(args) -> int:
    from ..cli import print_json

    design = filters.design_cls_lowpass(args.order, args.cutoff_hz, args.fs_hz, args.dp, args.ds)
    bad = [f for f in args.at if not 0 <= f <= args.fs_hz / 2]
    if bad:
        raise ConfigError(f"--at frequencies must lie between 0 and Nyquist ({args.fs_hz / 2:g} Hz): {bad}")
    fig = design.figures(args.at)
    if args.plot:
        plot_response(design, args.plot)
        fig["plot"] = args.plot
    if args.json:
        print_json(fig | {"taps": design.taps})
        return 0
    print(_text(fig))
    if args.taps:
        print("taps:", " ".join(f"{t:.10g}" for t in design.taps))
    return 0


def _text(fig: dict) -> str:
    lines = [
        f"CLS low-pass: order {fig['order']} ({fig['taps_count']} taps), cutoff {fig['cutoff_hz']:g} Hz at "
        f"{fig['fs_hz']:g} Hz, dp={fig['dp']:g}, ds={fig['ds']:g}; {fig['iterations']} exchange rounds",
        f"  DC gain                  {fig['dc_gain']:.6f}",
        f"  max passband deviation   {fig['max_passband_deviation']:.3g}  (0 to {fig['passband_edge_hz']:.2f} Hz)",
        f"  max stopband deviation   {fig['max_stopband_deviation']:.3g}  (from {fig['stopband_edge_hz']:.2f} Hz)",
        f"  transition               {fig['passband_edge_hz']:.2f} to {fig['stopband_edge_hz']:.2f} Hz;"
        f" -3 dB at {fig['minus_3db_hz']:.2f} Hz",
        f"  group delay              {fig['group_delay_samples']:g} samples = {fig['group_delay_ms']:g} ms",
    ]
    for f, db in fig["attenuation_db"].items():
        lines.append(f"  at {f:>6} Hz              {db:8.2f} dB")
    if "plot" in fig:
        lines.append(f"  plot written to {fig['plot']}")
    return "\n".join(lines)


def plot_response(design: filters.CLSDesign, path: str) -> None:
    """Magnitude response (linear near the passband, dB over the whole band) as a PNG, beside
    the unconstrained least-squares fit and the design the published max/min rule gives.
    matplotlib is imported only here."""
    import numpy as np
    from matplotlib.figure import Figure

    f = np.linspace(0, design.fs_hz / 2, 8192)
    curves = [(f"CLS (ours), dp={design.dp:g}, ds={design.ds:g}", "-", np.abs(design.amplitude(f)))]
    spec = (design.order, design.cutoff_hz, design.fs_hz)
    ls = filters.CLSDesign(filters.ls_lowpass(*spec), *spec, design.dp, design.ds, 0, 0.0, 0.0, np.zeros(0))
    curves.append(("unconstrained least squares", "--", np.abs(ls.amplitude(f))))
    try:
        pub = filters.design_cls_lowpass(*spec, design.dp, design.ds, rule="published")
        curves.append(("published rule (max vs upper, min vs lower only)", ":", np.abs(pub.amplitude(f))))
    except DesignError:
        pass  # the comparison curve is optional
    fig = Figure(figsize=(9, 6.5), layout="constrained")
    top, bottom = fig.subplots(2, 1)
    zoom = f <= min(design.fs_hz / 2, 4 * design.stopband_edge_hz)
    for label, style, amp in curves:
        top.plot(f[zoom], amp[zoom], style, label=label)
        bottom.plot(f, 20 * np.log10(np.maximum(amp, 1e-12)), style, label=label)
    top.axhspan(1 - design.dp, 1 + design.dp, color="g", alpha=0.2, label="1 +/- dp")
    top.axhspan(-design.ds, design.ds, color="r", alpha=0.2, label="+/- ds")
    marks = ((design.cutoff_hz, ":", "cutoff"), (design.crossing_hz(10 ** (-3 / 20)), "-.", "-3 dB"),
             (design.stopband_edge_hz, "--", "stopband edge"))
    for x, style, name in marks:
        top.axvline(x, color="k", ls=style, lw=0.8, label=f"{name} {x:.3g} Hz")
    top.set(xlabel="frequency (Hz)", ylabel="|H|", title=f"order {design.order} CLS low-pass at {design.fs_hz:g} Hz")
    top.legend(fontsize=8)
    bottom.axhline(20 * np.log10(design.ds), color="r", lw=0.8, label="ds")
    bottom.set(xlabel="frequency (Hz)", ylabel="dB", ylim=(-120, 5), xscale="log", xlim=(0.5, design.fs_hz / 2))
    bottom.legend(fontsize=8, loc="lower left")
    try:
        fig.savefig(path, dpi=110)
    except OSError as err:
        raise ConfigError(f"cannot write the plot to {path}: {err.strerror or err}") from err
