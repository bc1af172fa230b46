"""The multimap learners offline, beside GMRa and GMR (docs/results.md, "Multimap learners").

Two cases, each from its seeds:

- **square root** (seed 000's Fig. 7): 400 points, x ~ U(0, 4), y = +/- sqrt(x) + N(0, 0.05^2),
  the sign at random, in random order, standardised. ROGER's branch purity (the fraction of
  points whose expert's majority branch is their own) and expert count; then every model
  answers along a path x = 0.5 .. 4 (40 ticks) from its inputs alone: the error is the distance
  to the *nearest* branch (both are valid actions) and ``flips`` counts the ticks where the
  answer changes branch. GMR (5-component GMM), GMRa (a 5-state hmmlearn HMM of the points in
  their order), the HDP-HMM's states with seed 002's switch, and ROGER (closed loop on its own
  outputs, context 5).
- **aliasing** (tests/test_gmr.py's case): x rises 0 -> 1 with y = +1, visits (1, 2] with
  y = 0, falls 1 -> 0 with y = -1; 8 demonstrations train, one more (seed 99) tests. RMSE
  against the demonstrated y over the whole test and over the aliased ticks (x in [0, 1]).
  GMRa and GMR (5-state HMM), the HDP-HMM with the switch and with GMRa on its states, ROGER
  closed loop, and ROGER given the demonstrated outputs as its context (``observe``; not a
  policy: an upper bound of what its context can do).

    python experiments/multimap_offline.py --seeds 10 --json
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np


def _hmm(Z, lengths, n, seed):
    from forcelfd.hmm import HMMConfig, fit_hmm

    fit = fit_hmm(Z, lengths, n, HMMConfig(n_restarts=3), seed=seed)
    p = fit.params()
    occ = fit.model.predict_proba(Z, lengths).mean(axis=0)
    return p, occ / occ.sum()


def _branch_scores(y, x):
    """Mean distance to the nearest branch and the number of branch changes along the path."""
    r = np.sqrt(x)
    near = np.minimum(np.abs(y - r), np.abs(y + r))
    side = np.sign(y)
    return float(near.mean()), int(np.sum(side[1:] != side[:-1]))


def square_root_case(seed: int, hdp_iter: int) -> dict:
    from sklearn.mixture import GaussianMixture

    from forcelfd.gmr import GMR, GMRa
    from forcelfd.hdphmm import HDPConfig, HDPHMM
    from forcelfd.multimap import StateSwitch
    from forcelfd.roger import Roger, RogerConfig, branch_purity

    from forcelfd.multimap_cases import square_root

    X, Y, s, sc = square_root(seed)
    Z = np.column_stack([X, Y])
    path = np.linspace(0.5, 4.0, 40)
    xs = ((path - sc[0]) / sc[1])[:, None]
    unscale = lambda y: y * sc[3] + sc[2]  # noqa: E731
    out = {"seed": seed}
    t = time.perf_counter()
    r = Roger(RogerConfig(), seed=seed).fit(Z[:, :1], Z[:, 1])
    out["roger_fit_s"] = time.perf_counter() - t
    out["purity"] = float(branch_purity(r.assignments_, s))
    out["experts"] = r.n_experts_
    pred = r.predictor(input_mean=[sc[0]], input_scale=[sc[1]], output_mean=[sc[2]], output_scale=[sc[3]])
    out["ROGER"] = _branch_scores(pred.filter(path[:, None])[0][:, 0], path)
    gm = GaussianMixture(5, covariance_type="full", random_state=seed).fit(Z)
    out["GMR"] = _branch_scores(unscale(GMR(gm.weights_, gm.means_, gm.covariances_, [0], [1]).predict(xs)[:, 0]), path)
    p, _ = _hmm(Z, [len(Z)], 5, seed)
    gmra = GMRa(p["startprob"], p["transmat"], p["means"], p["covars"], [0], [1])
    out["GMRa"] = _branch_scores(unscale(gmra.filter(xs)[0][:, 0]), path)
    t = time.perf_counter()
    h = HDPHMM(HDPConfig(n_iter=hdp_iter, burn_in=hdp_iter * 2 // 3), seed=seed).fit(Z)
    out["hdp_fit_s"] = time.perf_counter() - t
    q = h.params()
    out["hdp_states"] = h.n_states_
    sw = StateSwitch(q["startprob"], q["transmat"], q["means"], q["covars"], [0], [1])
    out["HDP switch"] = _branch_scores(unscale(sw.filter(xs)[0][:, 0]), path)
    return out


def aliasing_case(seed: int, hdp_iter: int) -> dict:
    from forcelfd.gmr import GMR, GMRa
    from forcelfd.hdphmm import HDPConfig, HDPHMM
    from forcelfd.multimap import StateSwitch
    from forcelfd.roger import Roger, RogerConfig

    from forcelfd.multimap_cases import aliased_demos

    demos = aliased_demos(np.random.default_rng(seed))
    test = aliased_demos(np.random.default_rng(99 + seed), n_demos=1)[0]
    Z, lengths = np.vstack(demos), [len(d) for d in demos]
    x, y = test[:, :1], test[:, 1]
    aliased = np.flatnonzero(x[:, 0] <= 1.0)
    res = {"seed": seed}

    def score(name, yhat):
        e = yhat - y
        res[name] = [float(np.sqrt(np.mean(e ** 2))), float(np.sqrt(np.mean(e[aliased] ** 2)))]

    p, occ = _hmm(Z, lengths, 5, seed)
    score("GMRa", GMRa(p["startprob"], p["transmat"], p["means"], p["covars"], [0], [1]).filter(x)[0][:, 0])
    score("GMR", GMR(occ, p["means"], p["covars"], [0], [1]).predict(x)[:, 0])
    h = HDPHMM(HDPConfig(n_iter=hdp_iter, burn_in=hdp_iter * 2 // 3), seed=seed).fit(Z, lengths)
    q = h.params()
    res["hdp_states"] = h.n_states_
    score("HDP switch", StateSwitch(q["startprob"], q["transmat"], q["means"], q["covars"], [0], [1]).filter(x)[0][:, 0])
    score("HDP GMRa", GMRa(q["startprob"], q["transmat"], q["means"], q["covars"], [0], [1]).filter(x)[0][:, 0])
    r = Roger(RogerConfig(), seed=seed).fit(Z[:, :1], Z[:, 1])
    res["experts"] = r.n_experts_
    pred = r.predictor()
    score("ROGER", pred.filter(x)[0][:, 0])
    pred.reset()
    told = []
    for xt, yt in zip(x, y):
        told.append(pred.step(xt)[0])
        pred.observe(np.array([yt]))
    score("ROGER, told the outputs", np.array(told))
    return res


def plot_square_root(ax, seed: int) -> None:
    """The square root's points coloured by ROGER's expert, each large expert's SOGP mean
    where its points are, and GMR's answer (5-component GMM)."""
    from sklearn.mixture import GaussianMixture

    from forcelfd.gmr import GMR
    from forcelfd.multimap_cases import square_root
    from forcelfd.roger import Roger, RogerConfig

    X, Y, s, sc = square_root(seed)
    r = Roger(RogerConfig(), seed=seed).fit(X, Y)
    z = r.assignments_
    x, y = X[:, 0] * sc[1] + sc[0], Y * sc[3] + sc[2]
    ax.scatter(x, y, c=z, cmap="tab10", s=8, vmin=0, vmax=9, label="points, by ROGER's expert")
    pred = r.predictor(input_mean=[sc[0]], input_scale=[sc[1]], output_mean=[sc[2]], output_scale=[sc[3]])
    for k in range(r.n_experts_):
        own = np.sort(x[z == k])
        if len(own) >= 20:
            ax.plot(own, [pred.expert_outputs(np.array([v]))[k, 0] for v in own], "k-", lw=1)
    grid = np.linspace(0.05, 4.0, 80)
    gm = GaussianMixture(5, covariance_type="full", random_state=seed).fit(np.column_stack([X[:, 0], Y]))
    g = GMR(gm.weights_, gm.means_, gm.covariances_, [0], [1]).predict(((grid - sc[0]) / sc[1])[:, None])
    ax.plot(grid, g[:, 0] * sc[3] + sc[2], "r--", lw=2, label="GMR")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_title(f"square root, seed {seed}: ROGER's experts (black) and GMR (red)")
    ax.legend(loc="lower left", fontsize=8)


def plot_aliasing(ax, seed: int, hdp_iter: int) -> None:
    """The aliasing case's test demonstration and each model's answer, tick by tick."""
    from forcelfd.gmr import GMR, GMRa
    from forcelfd.hdphmm import HDPConfig, HDPHMM
    from forcelfd.multimap import StateSwitch
    from forcelfd.multimap_cases import aliased_demos
    from forcelfd.roger import Roger, RogerConfig

    demos = aliased_demos(np.random.default_rng(seed))
    test = aliased_demos(np.random.default_rng(99 + seed), n_demos=1)[0]
    Z, lengths = np.vstack(demos), [len(d) for d in demos]
    x = test[:, :1]
    p, occ = _hmm(Z, lengths, 5, seed)
    q = HDPHMM(HDPConfig(n_iter=hdp_iter, burn_in=hdp_iter * 2 // 3), seed=seed).fit(Z, lengths).params()
    r = Roger(RogerConfig(), seed=seed).fit(Z[:, :1], Z[:, 1])
    ax.plot(test[:, 1], "k-", lw=3, alpha=0.3, label="demonstrated")
    ax.plot(GMRa(p["startprob"], p["transmat"], p["means"], p["covars"], [0], [1]).filter(x)[0][:, 0], label="GMRa")
    ax.plot(GMR(occ, p["means"], p["covars"], [0], [1]).predict(x)[:, 0], label="GMR")
    ax.plot(StateSwitch(q["startprob"], q["transmat"], q["means"], q["covars"], [0], [1]).filter(x)[0][:, 0],
            label="HDP switch")
    ax.plot(r.predictor().filter(x)[0][:, 0], label="ROGER")
    ax.set_xlabel("tick (x rises 0-1, visits 1-2, falls 1-0)")
    ax.set_ylabel("y")
    ax.set_title(f"aliasing case, seed {seed}")
    ax.legend(fontsize=8)


def summarize(rows: list[dict], names: list[str]) -> dict:
    out = {}
    for n in names:
        a = np.array([r[n] for r in rows], dtype=float)
        out[n] = {"mean": a.mean(axis=0).round(4).tolist(), "max": a.max(axis=0).round(4).tolist()}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=10, help="seeds per case (default 10)")
    ap.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    ap.add_argument("--hdp-iter", type=int, default=300, help="HDP-HMM sweeps (default 300, 2/3 burn-in)")
    ap.add_argument("--json", action="store_true", help="one JSON object")
    ap.add_argument("--figure", default=None, metavar="PNG",
                    help="also draw both cases for --seed into this file (and compute nothing else)")
    args = ap.parse_args(argv)
    if args.figure:
        from forcelfd.figures import figure

        with figure(args.figure, (11, 4), 1, 2) as (left, right):
            plot_square_root(left, args.seed)
            plot_aliasing(right, args.seed, args.hdp_iter)
        print(args.figure)
        return 0
    seeds = range(args.seed, args.seed + args.seeds)
    sq = [square_root_case(s, args.hdp_iter) for s in seeds]
    al = [aliasing_case(s, args.hdp_iter) for s in seeds]
    doc = {
        "square_root": {"rows": sq, "purity_min": min(r["purity"] for r in sq),
                        "purity_at_least_0.95": int(sum(r["purity"] >= 0.95 for r in sq)), "n": len(sq),
                        "summary": summarize(sq, ["ROGER", "GMR", "GMRa", "HDP switch"])},
        "aliasing": {"rows": al, "n": len(al),
                     "summary": summarize(al, ["GMRa", "GMR", "HDP switch", "HDP GMRa", "ROGER",
                                               "ROGER, told the outputs"])},
    }
    if args.json:
        from forcelfd.jsonio import json_default

        json.dump(doc, sys.stdout, default=json_default)
        print()
        return 0
    print(f"square root, {len(sq)} seeds: ROGER purity min {doc['square_root']['purity_min']:.4f}, "
          f">= 0.95 in {doc['square_root']['purity_at_least_0.95']}")
    for n, v in doc["square_root"]["summary"].items():
        print(f"  {n:<12} distance to nearest branch {v['mean'][0]:.3f} (max {v['max'][0]:.3f}), "
              f"branch flips {v['mean'][1]:.1f} (max {v['max'][1]:.0f})")
    print(f"aliasing, {len(al)} seeds (RMSE all, RMSE aliased):")
    for n, v in doc["aliasing"]["summary"].items():
        print(f"  {n:<24} {v['mean'][0]:.3f} {v['mean'][1]:.3f}   (max {v['max'][0]:.3f} {v['max'][1]:.3f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
