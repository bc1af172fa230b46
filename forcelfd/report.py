"""Training report: a markdown page and PNG figures like the paper's Figs. 5, 6, 8, 14 and 15.

Figures (written next to ``report.md``):

- ``mi.png``: MI of every candidate input with every output (Figs. 5a, 6a);
- ``mifs.png``: the MIFS-U phases, conditional MI of every candidate and zeta (Figs. 5b-c, 6b-c);
- ``bic.png``: BIC against the number of states (Fig. 14);
- ``states.png``: the chosen HMM's states as 2-sigma ellipses in input and output space, and its
  transition matrix (Figs. 8, 15);
- ``reproduction.png``: one training demonstration replayed through GMRa and GMR (Figs. 10, 13).

Each plotting function draws on the ``ax`` it is given; :func:`forcelfd.figures.figure` makes
the figures (matplotlib's ``Figure`` on the Agg canvas, no pyplot state, no display needed).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import ConfigError
from .figures import figure
from .tables import markdown_table


def write_report(result, folder) -> Path:
    """Write ``report.md`` and the figures for a :class:`forcelfd.learn.TrainResult`."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"cannot create report folder {folder}: {err.strerror}") from err
    mifs, policy = result.mifs, result.policy
    with figure(folder / "mi.png", SIZE) as ax:
        plot_mi(ax, mifs)
    with figure(folder / "mifs.png", (3.0 * len(mifs.steps) + 1, 3.6), 1, len(mifs.steps), sharey=True) as axes:
        axes = np.atleast_1d(axes)
        for ax, step in zip(axes, mifs.steps):
            plot_mifs_step(ax, mifs, step)
        axes[0].set_ylabel("nats (mean over outputs)")
        axes[0].figure.suptitle(f"MIFS-U: selected {', '.join(mifs.selected_names)}", fontsize=10)
    with figure(folder / "bic.png", (5.5, 3.6)) as ax:
        plot_bic(ax, result.bic)
    with figure(folder / "states.png", (13, 4.2), 1, 3) as axes:
        dx = len(policy.input_names)
        in_dims = [0, 1] if dx >= 2 else [0, dx + _busiest_outputs(policy, 1)[0]]
        points = result.joint[:: max(1, len(result.joint) // 3000)]
        plot_state_ellipses(axes[0], policy, in_dims, points, "input space")
        plot_state_ellipses(axes[1], policy, [dx + j for j in _busiest_outputs(policy, 2)], points, "output space")
        plot_transitions(axes[2], policy.transmat)
    with figure(folder / "reproduction.png", (9, 7), 3, 1, sharex=True) as axes:
        plot_reproduction(axes, result)
    path = folder / "report.md"
    path.write_text(_markdown(result))
    return path


SIZE = (8.0, 4.0)  # the report's default figure size, inches


def plot_mi(ax, mifs) -> None:
    """Grouped bars: MI(x_i, y_j) per input i, one bar per output j (nats)."""
    n_in, n_out = mifs.mi.shape
    width = 0.8 / n_out
    x = np.arange(n_in)
    for j in range(n_out):
        ax.bar(x + (j - (n_out - 1) / 2) * width, mifs.mi[:, j], width, label=mifs.output_names[j])
    ax.set_xticks(x, mifs.input_names)
    ax.set_ylabel("mutual information (nats)")
    ax.set_title("MI of each input with each output")
    ax.legend(ncols=min(n_out, 6), fontsize=8)


def plot_mifs_step(ax, mifs, st) -> None:
    """One MIFS-U phase ``st``: the (conditional) MI of every input, mean over outputs; the
    phase's candidate in blue when taken, orange when it stopped the selection."""
    x = np.arange(len(mifs.input_names))
    vals = np.nan_to_num(st.cond_mi, nan=0.0)
    colors = ["#bbbbbb"] * len(x)
    colors[st.candidate] = "#2a7ab9" if st.taken else "#d9822b"
    ax.bar(x, vals, color=colors)
    ax.set_xticks(x, mifs.input_names, fontsize=8)
    title = "I(Y, x_i)" if st.step == 0 else f"step {st.step}: I(Y, x_i | S)"
    if st.zeta is not None:
        title += f"\nzeta = {st.zeta:.3f}" + ("" if st.taken else " (stop)")
    ax.set_title(title, fontsize=9)


def plot_bic(ax, bic) -> None:
    """BIC against the number of states; runs that hit ``n_iter`` crossed, the chosen size starred."""
    ax.plot(bic.states, bic.bic, "o-", color="#2a7ab9")
    bad = [i for i, f in enumerate(bic.fits) if not f.converged]
    if bad:
        ax.plot([bic.states[i] for i in bad], bic.bic[bad], "x", color="#c0392b", ms=10, label="hit n_iter")
        ax.legend()
    ax.plot([bic.best.n_states], [bic.best.bic], "*", color="#d9822b", ms=16)
    ax.set_xlabel("number of states")
    ax.set_ylabel("BIC")
    ax.set_title(f"{bic.best.n_states} states {_chosen_by(bic)}")


def plot_state_ellipses(ax, policy, dims: list[int], points: np.ndarray, title: str) -> None:
    """The policy's HMM states as 2-sigma ellipses over ``points`` (joint training samples,
    physical units) in the two joint-space dimensions ``dims`` (inputs first, then outputs)."""
    s = np.concatenate([policy.input_scale, policy.output_scale])
    m = np.concatenate([policy.input_mean, policy.output_mean])
    means = policy.means * s + m
    covars = policy.covars * np.outer(s, s)
    names = list(policy.input_names) + list(policy.output_names)
    ax.plot(points[:, dims[0]], points[:, dims[1]], ".", color="#cccccc", ms=2)
    for k in range(policy.n_states):
        _ellipse(ax, means[k, dims], covars[k][np.ix_(dims, dims)], f"C{k}", str(k))
    ax.set_xlabel(names[dims[0]])
    ax.set_ylabel(names[dims[1]])
    ax.set_title(title)


def plot_transitions(ax, transmat: np.ndarray) -> None:
    """The (N, N) transition matrix as an image with its values, and a colour bar."""
    im = ax.imshow(transmat, cmap="Blues", vmin=0, vmax=1)
    for (i, j), v in np.ndenumerate(transmat):
        ax.text(j, i, f"{v:.2f}", ha="center", va="center", fontsize=7, color="k" if v < 0.6 else "w")
    ax.set_xlabel("to state")
    ax.set_ylabel("from state")
    ax.set_title("transition matrix")
    ax.figure.colorbar(im, ax=ax, shrink=0.8)


def _busiest_outputs(policy, n: int) -> list[int]:
    """Outputs whose state means differ most (standardised), like the paper's joints 5 and 6."""
    dx = len(policy.input_names)
    spread = policy.means[:, dx:].std(axis=0)
    return [int(j) for j in np.argsort(-spread)[:n]]


def _ellipse(ax, mean, cov, color, label):
    from matplotlib.patches import Ellipse

    vals, vecs = np.linalg.eigh(cov)
    angle = np.degrees(np.arctan2(vecs[1, -1], vecs[0, -1]))
    w, h = 2 * 2 * np.sqrt(np.maximum(vals[::-1], 0))  # 2 sigma
    ax.add_patch(Ellipse(mean, w, h, angle=angle, facecolor=color, alpha=0.35, edgecolor=color))
    ax.annotate(label, mean, ha="center", va="center", fontsize=8)


def plot_reproduction(axes, result) -> None:
    """On three ``axes``: the inputs of the first training demonstration, then its two busiest
    outputs as the teacher gave them and as GMRa and GMR reproduce them from those inputs."""
    import dataclasses

    policy, demo = result.policy, result.dataset.demos[0]
    X = result.dataset.demo_inputs(demo, result.mifs.selected)
    t = (demo.t_ns - demo.t_ns[0]) / 1e9
    runs = {}
    for reg in ("gmra", "gmr"):
        p = policy if policy.regression == reg else dataclasses.replace(policy, regression=reg)
        p.reset()
        runs[reg] = np.array([p.step(x) for x in X])
    for i, name in enumerate(policy.input_names[: min(4, X.shape[1])]):
        axes[0].plot(t, X[:, i], label=name)
    axes[0].legend(fontsize=8)
    axes[0].set_title("inputs of demonstration 0")
    for ax, j in zip(axes[1:], _busiest_outputs(policy, 2)):
        ax.plot(t, demo.outputs[:, j], "k-", lw=1.5, label="teacher")
        ax.plot(t, runs["gmra"][:, j], "--", color="#c0392b", label="GMRa")
        ax.plot(t, runs["gmr"][:, j], ":", color="#2a7ab9", label="GMR")
        ax.set_ylabel(policy.output_names[j])
        ax.legend(fontsize=8)
    axes[-1].set_xlabel("time (s)")


def _markdown(result) -> str:
    p, mifs, bic, ds = result.policy, result.mifs, result.bic, result.dataset
    lines = [
        f"# Training report: {ds.task}", "",
        f"- demonstrations: {len(ds.demos)} ({ds.n_samples} samples at {ds.rate_hz:g} Hz)",
        f"- sessions: " + ", ".join(f"`{s['path'].rsplit('/', 1)[-1]}` ({s['sha256'][:12]})" for s in ds.sessions),
        f"- skipped: {len(ds.skipped)}" + (" (" + "; ".join(ds.skipped[:5]) + ")" if ds.skipped else ""),
        f"- selected inputs (MIFS-U, {_rule(mifs)}): **{', '.join(mifs.selected_names)}**"
        + (f"; state inputs {', '.join(ds.state_names)}" if ds.state_names else ""),
        f"- HMM: **{bic.best.n_states} states** {_chosen_by(bic)}; regression in the policy: {p.regression}",
        f"- time: " + ", ".join(f"{k} {v:.1f} s" for k, v in result.timings_s.items()), "",
        "## Mutual information (nats)", "", "![MI](mi.png)", "",
        markdown_table(["input"] + mifs.output_names + ["mean"],
               [[n] + [f"{v:.3f}" for v in row] + [f"{r:.3f}"]
                for n, row, r in zip(mifs.input_names, mifs.mi, mifs.relevance)]),
        "", "## MIFS-U phases", "", "![MIFS-U](mifs.png)", "",
        markdown_table(["step", "candidate", "conditional MI", "zeta", "taken"],
               [[s.step, mifs.input_names[s.candidate], f"{s.cond_mi[s.candidate]:.4f}",
                 "" if s.zeta is None else f"{s.zeta:.3f}", "yes" if s.taken else "no"] for s in mifs.steps]),
        f"", f"Stopped: {mifs.stop_reason}.", "", "## BIC", "", "![BIC](bic.png)", "",
        markdown_table(["states", "BIC", "log-likelihood", "parameters", "EM iterations", "converged"],
               [[f.n_states, f"{f.bic:.1f}", f"{f.log_likelihood:.1f}", f.n_params, f.n_iter,
                 "yes" if f.converged else "**no**"] for f in bic.fits]),
        "", "## The chosen HMM", "", "![states](states.png)", "",
        "## Reproduction of the training demonstrations (RMSE, output units)", "",
        "![reproduction](reproduction.png)", "",
        markdown_table(["regression"] + ds.output_names,
               [[reg] + [f"{v:.4g}" for v in vals.values()] for reg, vals in result.fit_rmse.items()]), "",
    ]
    return "\n".join(lines)


def _rule(mifs) -> str:
    c = mifs.config
    return f"k = {c.k}" if c.phi is None else (f"phi = {c.phi}" + (f", k <= {c.k}" if c.k else ""))


def _chosen_by(bic) -> str:
    """How the state count came: the BIC sweep, or a multimap learner (docs/multimap.md)."""
    return {"hdp": "found by the sticky HDP-HMM", "roger": "(experts) found by ROGER"}.get(
        getattr(bic, "criterion", ""), "chosen by BIC")
