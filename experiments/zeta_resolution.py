"""How MIFS-U's stopping ratio zeta depends on the histogram's resolution, and how much of it
is the estimator's own floor (issue 21: phi = 0.3 keeps {Ty, Tx} where the paper keeps
{Tx, Ty, Fx}).

    python experiments/zeta_resolution.py bib40.mcap [more.mcap ...] [--bins 8,12,16,24,32] [--json]

For each session and bin count (quantile bins, the default placement) it runs MIFS-U with
k = 3 three ways and prints the inputs chosen and zeta at steps 2 and 3:

- ``plug-in``: the MI as ``forcelfd train`` computes it (:func:`forcelfd.mifs.select_inputs`;
  the script checks that its own MI matrices give the same zeta to 1e-12); every reading runs
  the toolkit's own selection on its matrices (:func:`forcelfd.mifs.select_from_mi`);
- ``miller-madow``: every MI with the Miller-Madow correction, ``- (m_xy - m_x - m_y + 1) / 2N``
  over occupied bins (the correction for independent samples);
- ``null-subtracted``: every MI less its floor measured on these recordings: the MI of the
  input with the output (or the other input) circularly shifted by a random offset between a
  quarter and three quarters of the recording, same bins, averaged over ``--shuffles`` offsets.
  The shift breaks the pairing and the demonstrations' common time course but keeps each
  signal's distribution and autocorrelation, which the Miller-Madow term ignores (50 Hz
  samples with tau of 20-30 ticks: docs/learning.md, "HMM and BIC").

A measurement, not a setting: the toolkit's MIFS-U is unchanged.
"""

import argparse
import json

import numpy as np

from forcelfd.dataset import DatasetConfig, load_sessions
from forcelfd.cli import script_errors
from forcelfd.mi import bin_edges, entropy, mutual_information
from forcelfd.mifs import MIFSConfig, select_from_mi, select_inputs


def _mi_and_occupancy(x, y, ex, ey):
    joint, _, _ = np.histogram2d(x, y, bins=[ex, ey])
    m_xy = int(np.count_nonzero(joint))
    m_x = int(np.count_nonzero(joint.sum(axis=1)))
    m_y = int(np.count_nonzero(joint.sum(axis=0)))
    return mutual_information(x, y, edges_x=ex, edges_y=ey), m_xy - m_x - m_y + 1


def _null(a, b, ea, eb, shifts):
    """Mean MI of a with b circularly shifted by each of ``shifts``."""
    return float(np.mean([mutual_information(a, np.roll(b, k), edges_x=ea, edges_y=eb) for k in shifts]))


def _zetas(mi, red, h, k=3):
    """MIFS-U with k steps on these matrices (forcelfd.mifs's own selection, phi off)."""
    selected, _, _, zetas = select_from_mi(mi, red, h, MIFSConfig(k=k, phi=None))
    return selected, zetas


def readings(X, Y, bins, shifts, names=None, out_names=None):
    """The three readings of MIFS-U (k = 3) on (T, n_in) inputs ``X`` and (T, n_out) outputs
    ``Y`` with ``bins`` quantile bins; the floor from circular shifts of ``shifts`` samples."""
    N, nx, ny = X.shape[0], X.shape[1], Y.shape[1]
    names = list(names or [f"x{i}" for i in range(nx)])
    ex = [bin_edges(c, bins, "quantile") for c in X.T]
    ey = [bin_edges(c, bins, "quantile") for c in Y.T]
    mi = np.zeros((nx, ny)); mm = np.zeros((nx, ny)); nul = np.zeros((nx, ny))
    for i in range(nx):
        for j in range(ny):
            mi[i, j], d = _mi_and_occupancy(X[:, i], Y[:, j], ex[i], ey[j])
            mm[i, j] = mi[i, j] - d / (2 * N)
            nul[i, j] = _null(X[:, i], Y[:, j], ex[i], ey[j], shifts)
    red = np.zeros((nx, nx)); red_mm = np.zeros((nx, nx)); red_nul = np.zeros((nx, nx))
    for i in range(nx):
        for j in range(i + 1, nx):
            r, d = _mi_and_occupancy(X[:, i], X[:, j], ex[i], ex[j])
            red[i, j] = red[j, i] = r
            red_mm[i, j] = red_mm[j, i] = r - d / (2 * N)
            red_nul[i, j] = red_nul[j, i] = _null(X[:, i], X[:, j], ex[i], ex[j], shifts)
    h = np.array([entropy(c, edges=ex[i]) for i, c in enumerate(X.T)])
    h_mm = h + np.array([np.count_nonzero(np.histogram(c, ex[i])[0]) - 1 for i, c in enumerate(X.T)]) / (2 * N)

    ref = select_inputs(X, Y, MIFSConfig(k=min(3, nx), phi=None, bins=bins, strategy="quantile"), names, out_names)
    sel, z = _zetas(mi, red, h, k=min(3, nx))
    if sel != ref.selected or not np.allclose(z, ref.zeta, rtol=0, atol=1e-12):
        raise SystemExit(f"recomputation differs from forcelfd.mifs: {sel} {z} against {ref.selected} {ref.zeta}")
    row = {"bins": bins, "n_samples": N}
    for kind, (m, r, hh) in {"plug-in": (mi, red, h), "miller-madow": (mm, red_mm, h_mm),
                             "null-subtracted": (mi - nul, red - red_nul, h)}.items():
        s, zz = _zetas(m, r, hh, k=min(3, nx))
        row[kind] = {"selected": [names[i] for i in s], "zeta": [round(v, 4) for v in zz],
                     "relevance": dict(zip(names, np.round(m.mean(axis=1), 4).tolist()))}
    row["floor_relevance"] = dict(zip(names, np.round(nul.mean(axis=1), 4).tolist()))
    return row


def shifts_for(N, shuffles, seed):
    """``shuffles`` circular shifts between a quarter and three quarters of ``N`` samples."""
    return np.random.default_rng(seed).integers(N // 4, 3 * N // 4, size=shuffles)


def measure(path, bins_list, shuffles, seed):
    ds = load_sessions([path], DatasetConfig(task="ball-in-box", wrench_frame="base"))
    X, Y = ds.candidates(), ds.targets()
    shifts = shifts_for(X.shape[0], shuffles, seed)
    rows = [readings(X, Y, b, shifts, ds.candidate_names, ds.target_names) for b in bins_list]
    return {"session": str(path), "demos": len(ds.lengths), "rows": rows}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sessions", nargs="+")
    ap.add_argument("--bins", default="8,12,16,24,32")
    ap.add_argument("--shuffles", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    try:
        bins_list = [int(b) for b in a.bins.split(",")]
        if min(bins_list) < 2 or a.shuffles < 1:
            raise ValueError
    except ValueError:
        raise SystemExit(f"zeta_resolution: error: --bins takes counts of at least 2, comma separated, and --shuffles "
                         f"at least 1; got {a.bins!r} and {a.shuffles}") from None
    with script_errors("zeta_resolution"):
        out = [measure(p, bins_list, a.shuffles, a.seed) for p in a.sessions]
    if a.json:
        print(json.dumps(out, indent=1))
        return out
    for s in out:
        print(f"{s['session']} ({s['demos']} demonstrations)")
        for r in s["rows"]:
            cells = "  ".join(f"{k}: {','.join(r[k]['selected'])} zeta {r[k]['zeta'][0]:.3f} {r[k]['zeta'][1]:.3f}"
                              for k in ("plug-in", "miller-madow", "null-subtracted"))
            print(f"  {r['bins']:3d} bins  {cells}")
    return out


if __name__ == "__main__":
    main()
