"""Figures of results, drawn on matplotlib axes.

Every plotting function takes the ``ax`` to draw on, as gmr's ``plot_error_ellipses(ax, gmm)``
does, so it can be one panel of a caller's figure.  :func:`figure` is the one figure helper:
a ``Figure`` on the Agg canvas (no pyplot state, no display), saved when its block ends::

    with figure(out / "results_states.png", (5.5, 3.6)) as ax:
        plot_success_by_states(ax, res)

matplotlib is imported inside the functions: importing this module costs nothing.
"""

from __future__ import annotations

from contextlib import contextmanager

import numpy as np

from .stats import rate, trials_of

DPI = 110


@contextmanager
def figure(path, size: tuple[float, float], nrows: int = 1, ncols: int = 1, dpi: float = DPI, **subplots):
    """A ``size`` (inches) figure of ``nrows`` x ``ncols`` axes (constrained layout), yielded as
    ``Figure.subplots(nrows, ncols, **subplots)`` returns them, and saved to ``path`` (PNG at
    ``dpi``) when the block ends without an error."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from pathlib import Path

    from .errors import ConfigError

    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    yield fig.subplots(nrows, ncols, **subplots)
    try:  # its folder made as a policy's or a session's is; a failure is one line, not a traceback
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=dpi)
    except OSError as err:
        raise ConfigError(f"cannot write the figure {path}: {err.strerror or err}") from err


def plot_rmse_per_joint(ax, mifs: dict) -> None:
    """Grouped bars of the joint-trajectory RMSE (degrees) per joint for each input set of the
    MIFS-U assessment (the paper's Fig. 12)."""
    x, width = np.arange(6), 0.27
    for k, (case, v) in enumerate(mifs["cases"].items()):
        ax.bar(x + (k - 1) * width, v["rmse_deg"], width, label=f"{case}: {', '.join(v['inputs'])}")
    ax.set_xticks(x, [f"q{j + 1}" for j in range(6)])
    ax.set_ylabel("RMSE (degrees)")
    ax.set_title("Joint-trajectory RMSE on held-out demonstrations")
    ax.legend(fontsize=8)


def _bars_by_start(summary: list[dict], names: list[str], starts: list[str]):
    """(controller, its rows per start (None where it has none), bar positions) for each of ``names``."""
    by = {(r["controller"], r["start"]): r for r in summary}
    x, width = np.arange(len(starts)), 0.8 / len(names)
    for k, n in enumerate(names):
        yield n, [by.get((n, s)) for s in starts], x + (k - (len(names) - 1) / 2) * width, width


def plot_success_by_start(ax, summary: list[dict], names: list[str], starts: list[str]) -> None:
    """Success rate (%) per start and controller (rows of :func:`forcelfd.stats.summarize`):
    the eventual success as a pale bar and, when the rows have one, the success within the
    strict limit (never more) as a solid bar inside it."""
    strict = any("strict_success" in r for r in summary)
    for k, (n, rows, xs, width) in enumerate(_bars_by_start(summary, names, starts)):
        ax.bar(xs, [100 * r["success"] if r else 0 for r in rows], width, color=f"C{k}",
               alpha=0.4 if strict else 1.0, label=n)
        if strict:
            ax.bar(xs, [100 * r["strict_success"] if r else 0 for r in rows], width * 0.6, color=f"C{k}")
    ax.set_ylabel("success (%)")
    if strict:
        ax.set_title("success eventually (pale) and within the strict limit (solid)", fontsize=9)
    ax.legend(ncols=len(names), fontsize=8)


def plot_time_by_start(ax, summary: list[dict], names: list[str], starts: list[str],
                       ylabel: str = "time to success (s)") -> None:
    """Mean ± std time of the successful trials per start and controller."""
    for n, rows, xs, width in _bars_by_start(summary, names, starts):
        mean = [r["mean_s"] if r and r["mean_s"] is not None else np.nan for r in rows]
        std = [r["std_s"] if r and r["std_s"] is not None else 0.0 for r in rows]
        ax.bar(xs, mean, width, yerr=std, capsize=2, label=n)
    ax.set_ylabel(ylabel)
    ax.set_xticks(np.arange(len(starts)), starts)
    ax.set_xlabel("initial position")


def plot_success_by_states(ax, res: dict) -> None:
    """Success (%) against the HMM size of the model-size experiment, from the trained
    positions and from random starts: eventually (solid) and within the strict limit
    ``max_trial_s`` (dashed)."""
    counts, strict = res["config"]["state_counts"], res["config"].get("max_trial_s")
    for k, (label, pick) in enumerate((("trained positions", lambda r: r["start"] != "random"),
                                       ("random starts", lambda r: r["start"] == "random"))):
        scores = [(None, "o-", "eventually")] + ([] if strict is None else [(strict, "s--", f"within {strict:g} s")])
        for limit, style, when in scores:
            rates = [rate([r for r in trials_of(res, "states", f"{n} states") if pick(r)], limit) for n in counts]
            ax.plot(counts, [100 * (v or 0) for v in rates], style, color=f"C{k}", label=f"{label}, {when}")
    ax.set_xlabel("HMM states")
    ax.set_ylabel("success (%)")
    ax.set_ylim(-5, 105)
    ax.legend()


def plot_poured_volumes(ax, trials: list[dict], conditions=("trained", "interpolated", "extrapolated"),
                        target_ml: float = 100.0, tolerance_ml: float = 15.0) -> None:
    """Poured volume (ml) against the fill at the start of each drink, one marker per condition,
    over the band of ``target_ml`` ± ``tolerance_ml``."""
    ax.axhspan(target_ml - tolerance_ml, target_ml + tolerance_ml, color="#dddddd",
               label=f"{target_ml:g} ± {tolerance_ml:g} ml")
    for k, cond in enumerate(conditions):
        rs = [r for r in trials if r["condition"] == cond]
        ax.plot([r["fill_ml"] for r in rs], [r["poured_ml"] for r in rs], "o^s"[k], color=f"C{k}", label=cond)
    ax.set_xlabel("fill at the start of the drink (ml)")
    ax.set_ylabel("poured (ml)")
    ax.invert_xaxis()
    ax.legend(fontsize=8)


def plot_tilt_trajectories(ax, pairs: list[tuple[dict, dict]], title: str = "") -> None:
    """The bottle's tilt q6(t) - q6(0) (rad) against the time from the drink's start, for each
    (policy drink, teacher drink) of ``pairs`` (trial results with ``start``, ``q6_rad``
    sampled every ``q6_dt_s``): the policy solid, the teacher's drink from the same fill and
    bottle dashed, one colour per fill level (``start``)."""
    levels = sorted({pair[0]["start"] for pair in pairs}, key=float, reverse=True)
    labelled = set()
    for pair in pairs:
        k = levels.index(pair[0]["start"])
        first = pair[0]["start"] not in labelled
        labelled.add(pair[0]["start"])
        for r, style, who in zip(pair, ("-", "--"), ("policy", "teacher")):
            q = np.asarray(r["q6_rad"], dtype=float)
            ax.plot(np.arange(len(q)) * r["q6_dt_s"], q - q[0], style, color=f"C{k % 10}", lw=0.8,
                    label=f"{who}, {float(r['start']):.0f} ml" if first else None)
    ax.set_xlabel("time from the drink's start (s)")
    ax.set_ylabel("tilt q6 (rad)")
    if title:
        ax.set_title(title)
    if pairs:
        ax.legend(fontsize=7)


def plot_teaching_profile(ax, profile: dict, label: str | None = None) -> None:
    """Cumulative teaching time over session time (seed 001's Fig. 6) from
    :func:`forcelfd.teaching.teaching_profile`: a line through its points (one per change of
    source), rising while the teacher is in control, flat otherwise."""
    t, taught = zip(*profile["timeline"]) if profile.get("timeline") else ((0.0,), (0.0,))
    ax.plot(t, taught, label=label)
    ax.set_xlabel("session time (s)")
    ax.set_ylabel("teacher in control, cumulative (s)")
    ax.set_title("Teaching profile")
    if label:
        ax.legend()


def plot_success_vs_teacher_time(ax, profile: dict) -> None:
    """The learner's success against the teacher's minutes (seed 001's success marks over a
    teaching session) from :func:`forcelfd.teaching.teaching_profile`'s ``per_trial``: after
    each trial, the trials the learners did alone so far against the teacher's cumulative
    minutes so far.  A vertical run is learner successes that cost the teacher nothing, a
    horizontal step teacher time; each trial is marked by its outcome (the learners alone,
    with the teacher's help, failed)."""
    trials = profile.get("per_trial") or []
    x = np.array([(t["teacher_before_s"] + t["teacher_s"]) / 60.0 for t in trials])
    alone = np.array([t["success"] and t["teacher_s"] == 0 for t in trials], dtype=bool)
    helped = np.array([t["success"] and t["teacher_s"] > 0 for t in trials], dtype=bool)
    y = np.cumsum(alone)
    ax.plot(np.r_[0.0, x], np.r_[0, y], color="k", lw=1)
    for mask, marker, color, name in ((alone, "o", "tab:green", "learners alone"),
                                      (helped, "^", "tab:orange", "with the teacher"),
                                      (~(alone | helped), "s", "tab:red", "failed")):
        if mask.any():
            ax.scatter(x[mask], y[mask], marker=marker, color=color, label=name, zorder=3)
    ax.set_xlabel("teacher in control, cumulative (min)")
    ax.set_ylabel("trials the learners did alone, cumulative")
    ax.set_title(f"The learner's success against teacher time ({len(trials)} trials)")
    if len(trials):
        ax.legend(fontsize="small")
