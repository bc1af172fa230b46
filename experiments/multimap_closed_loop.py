"""The multimap learners in closed loop beside GMRa (issue 23): tables and figures from
`forcelfd replay --json` runs of each model on the same trials, and from `pouring_trace.py`'s
return decisions.

    python experiments/multimap_closed_loop.py \\
        --ball random GMRa gmra_random.json --ball random ROGER roger_random.json ... \\
        --ball positions GMRa gmra_pos.json ... \\
        --pour GMRa pour_gmra.json --pour ROGER pour_roger.json ... \\
        --returns teacher ret_teacher.jsonl --returns GMRa ret_gmra.jsonl ... \\
        [--reference GMRa] [--figures docs/img/multimap] [--json]

``--ball CASE LABEL FILE``: a ball-in-box run (CASE names the starts, e.g. ``random`` or
``positions``); ``--pour LABEL FILE``: a pouring run; ``--returns LABEL FILE``: the JSON lines
`pouring_trace.py` printed for LABEL's drinks (``teacher`` for the scripted teacher's).
Every model of a case must have run the same trials as ``--reference`` (the same seeds, and
for ball-in-box the same starts): each is compared with it paired, by the exact two-sided
McNemar test on the trials only one of the two solved (scipy's binomial test of the
discordant counts). Rates carry their exact 95 % interval (``forcelfd.stats.interval``).
The return decisions are compared with the teacher's on the same drinks (same fill and
seed). ``--figures PREFIX``: ``PREFIX_ball_in_box.png`` (one panel per case) and
``PREFIX_pouring.png`` (poured volume per fill level; each model's return against the
teacher's).
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from forcelfd.stats import interval, within

STRICT_S = 20.0  # the paper's strict limit (docs/results.md)


class PairingError(ValueError):
    """Two runs that are compared did not run the same trials."""


def load(path: str) -> list[dict]:
    with open(path) as f:
        return json.load(f)["trials"]


def load_lines(path: str) -> list[dict]:
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def mcnemar(ref: list[bool], other: list[bool]) -> dict:
    """Paired successes: the trials only the reference solved, only the other, and the exact
    two-sided McNemar p-value (binomial test of the discordant counts at 1/2)."""
    from scipy.stats import binomtest

    b = sum(a and not c for a, c in zip(ref, other))
    c = sum(c and not a for a, c in zip(ref, other))
    p = float(binomtest(b, b + c, 0.5).pvalue) if b + c else 1.0
    return {"only_reference": b, "only_model": c, "p_two_sided": p}


def check_paired(name: str, ref: list[dict], rows: list[dict], keys: tuple) -> None:
    if len(ref) != len(rows):
        raise PairingError(f"{name}: {len(rows)} trials against the reference's {len(ref)}")
    for k in keys:
        if [r.get(k) for r in ref] != [r.get(k) for r in rows]:
            raise PairingError(f"{name}: not the reference's trials (their {k} differ)")


def rate(k: int, n: int) -> dict:
    return {"k": k, "n": n, "rate": k / n if n else None, "ci95": interval(k, n)}


def ball_case(runs: dict, reference: str) -> dict:
    """Rows of one ball-in-box case: ``runs`` label -> trials."""
    ref = runs.get(reference)
    out = {}
    for label, rows in runs.items():
        ok = [within(r) for r in rows]
        t = [r["time_s"] for r in rows if r["success"]]
        fails: dict[str, int] = {}
        for r in rows:
            if not r["success"]:
                fails[r["outcome"]] = fails.get(r["outcome"], 0) + 1
        row = {"eventually": rate(sum(ok), len(rows)),
               "strict": rate(sum(within(r, STRICT_S) for r in rows), len(rows)),
               "median_s": float(np.median(t)) if t else None, "failures": dict(sorted(fails.items()))}
        if ref is not None and label != reference:
            check_paired(label, ref, rows, ("seed", "start_xy", "initial_position"))
            row["paired"] = mcnemar([within(r) for r in ref], ok)
        out[label] = row
    return out


def pour_case(runs: dict, reference: str) -> dict:
    ref = runs.get(reference)
    out = {}
    for label, rows in runs.items():
        ok = [within(r) for r in rows]
        poured = np.array([r["poured_ml"] for r in rows], dtype=float)
        levels = sorted({r["fill_ml"] for r in rows}, reverse=True)
        per = {}
        for lv in levels:
            rs = [r for r in rows if r["fill_ml"] == lv]
            v = np.array([r["poured_ml"] for r in rs], dtype=float)
            per[f"{lv:g}"] = {"n": len(rs), "success": sum(within(r) for r in rs), "mean_ml": float(v.mean()),
                              "sd_ml": float(v.std(ddof=1)) if len(v) > 1 else 0.0}
        row = {"success": rate(sum(ok), len(rows)), "returned": sum(bool(r.get("returned")) for r in rows),
               "poured_mean_ml": float(poured.mean()), "poured_sd_ml": float(poured.std(ddof=1)) if len(poured) > 1 else 0.0,
               "per_level": per}
        if ref is not None and label != reference:
            check_paired(label, ref, rows, ("seed", "fill_ml"))
            row["paired"] = mcnemar([within(r) for r in ref], ok)
        out[label] = row
    return out


RETURNED = ("success", "missed")  # a drink that ended with the bottle back upright


def returns_case(runs: dict, teacher: str = "teacher") -> dict:
    """Each controller's return decisions (pouring_trace.py's lines), over the drinks that
    ended with the bottle back (outcome success or missed: a held or timed-out drink has no
    return), and, beside the teacher's on the same drinks (same fill, in the same order; both
    back), the paired differences."""
    ref = runs.get(teacher)
    out = {}
    for label, rows in runs.items():
        back = [r for r in rows if r["outcome"] in RETURNED]
        left = np.array([r["left_at_return_ml"] for r in back], dtype=float)
        ts = np.array([r["return_s"] for r in back], dtype=float)
        row = {"n": len(rows), "returned": len(back),
               "return_s": float(ts.mean()) if len(back) else None,
               "left_at_return_ml": float(left.mean()) if len(back) else None,
               "left_sd_ml": float(left.std(ddof=1)) if len(back) > 1 else 0.0,
               "after_ml": float(np.mean([r["after_ml"] for r in back])) if back else None,
               "poured_ml": float(np.mean([r["poured_ml"] for r in rows]))}
        if ref is not None and label != teacher:
            check_paired(label, ref, rows, ("fill_ml",))
            both = [(m, t) for m, t in zip(rows, ref) if m["outcome"] in RETURNED and t["outcome"] in RETURNED]
            dl = np.array([m["left_at_return_ml"] - t["left_at_return_ml"] for m, t in both], dtype=float)
            dt = np.array([m["return_s"] - t["return_s"] for m, t in both], dtype=float)
            row["vs_teacher"] = {"n": len(both), "left_ml_mean": float(dl.mean()) if len(both) else None,
                                 "left_ml_sd": float(dl.std(ddof=1)) if len(dl) > 1 else 0.0,
                                 "return_s_mean": float(dt.mean()) if len(both) else None,
                                 "return_s_sd": float(dt.std(ddof=1)) if len(dt) > 1 else 0.0}
        out[label] = row
    return out


def _pct(r: dict) -> str:
    lo, hi = r["ci95"] or (float("nan"), float("nan"))
    return f"{r['k']}/{r['n']} ({100 * lo:.1f}-{100 * hi:.1f} %)"


def _p(pr: dict | None) -> str:
    return "-" if pr is None else f"{pr['only_reference']} / {pr['only_model']}, p = {pr['p_two_sided']:.2g}"


def tables(doc: dict, reference: str) -> str:
    lines = []
    for case, rows in doc.get("ball", {}).items():
        lines += [f"ball-in-box, {case} starts", "",
                  f"| model | trials | out eventually (exact 95 %) | within {STRICT_S:g} s | median time (s) | failures "
                  f"| only {reference} / only the model, McNemar |", "|---|---|---|---|---|---|---|"]
        for label, r in rows.items():
            f = ", ".join(f"{k} {v}" for k, v in r["failures"].items()) or "-"
            med = "-" if r["median_s"] is None else f"{r['median_s']:.2f}"
            lines.append(f"| {label} | {r['eventually']['n']} | {_pct(r['eventually'])} | {_pct(r['strict'])} | {med} "
                         f"| {f} | {_p(r.get('paired'))} |")
        lines.append("")
    if doc.get("pouring"):
        lines += ["pouring", "", f"| model | drinks | within 100 +/- 15 ml and back upright | returned | poured (ml) "
                  f"| per level (ml) | only {reference} / only the model, McNemar |", "|---|---|---|---|---|---|---|"]
        for label, r in doc["pouring"].items():
            per = ", ".join(f"{k}: {v['mean_ml']:.1f}" for k, v in r["per_level"].items())
            lines.append(f"| {label} | {r['success']['n']} | {_pct(r['success'])} | {r['returned']} "
                         f"| {r['poured_mean_ml']:.1f} +/- {r['poured_sd_ml']:.1f} | {per} | {_p(r.get('paired'))} |")
        lines.append("")
    if doc.get("returns"):
        lines += ["pouring's return decision (the drinks that came back)", "",
                  "| controller | drinks | back | return at (s) | left the bottle by then (ml) | left after (ml) "
                  "| poured, all drinks (ml) | minus the teacher's, same drinks: left (ml), return (s) |",
                  "|---|---|---|---|---|---|---|---|"]
        for label, r in doc["returns"].items():
            v = r.get("vs_teacher")
            d = "-" if v is None or not v["n"] else (f"{v['left_ml_mean']:+.1f} +/- {v['left_ml_sd']:.1f}, "
                                                     f"{v['return_s_mean']:+.2f} +/- {v['return_s_sd']:.2f} (n = {v['n']})")
            if r["returned"]:
                at = f"{r['return_s']:.2f} | {r['left_at_return_ml']:.1f} +/- {r['left_sd_ml']:.1f} | {r['after_ml']:.1f}"
            else:
                at = "- | - | -"
            lines.append(f"| {label} | {r['n']} | {r['returned']} | {at} | {r['poured_ml']:.1f} | {d} |")
        lines.append("")
    return "\n".join(lines)


def plot_ball(axes, ball: dict) -> None:
    """One panel per case: each model's success eventually and within 20 s, with intervals."""
    for ax, (case, rows) in zip(axes, ball.items()):
        labels = list(rows)
        y = np.arange(len(labels))
        for off, key, name, alpha in ((-0.18, "eventually", "out within 60 s", 1.0), (0.18, "strict", f"within {STRICT_S:g} s", 0.45)):
            rr = [rows[m][key] for m in labels]
            v = np.array([r["rate"] for r in rr]) * 100
            lo = v - np.array([r["ci95"][0] for r in rr]) * 100
            hi = np.array([r["ci95"][1] for r in rr]) * 100 - v
            ax.barh(y + off, v, 0.34, xerr=[lo, hi], alpha=alpha, capsize=3, color="C0", label=name)
        ax.set_yticks(y, [f"{m} (n={rows[m]['eventually']['n']})" for m in labels])
        ax.invert_yaxis()
        ax.set_xlim(0, 100)
        ax.set_xlabel("success (%), exact 95 % interval")
        ax.set_title(f"ball-in-box, {case} starts")
        ax.legend(fontsize=8, loc="lower right")


def plot_pouring(axes, pouring: dict, returns: dict) -> None:
    """Poured volume per fill level for each model (``pouring``: :func:`pour_case`'s rows), and
    each model's return against the teacher's on the same drinks (``returns``: label -> the
    lines of pouring_trace.py)."""
    ax = axes[0]
    labels = list(pouring)
    ax.axhspan(85, 115, color="0.9", label="100 +/- 15 ml")
    for i, m in enumerate(labels):
        per = pouring[m]["per_level"]
        x = np.array([float(k) for k in per]) + (i - (len(labels) - 1) / 2) * 6
        ax.errorbar(x, [v["mean_ml"] for v in per.values()], [v["sd_ml"] for v in per.values()], fmt="o-", ms=4,
                    capsize=2, label=f"{m} ({pouring[m]['success']['k']}/{pouring[m]['success']['n']})")
    ax.set_xlabel("fill level before the drink (ml)")
    ax.set_ylabel("poured (ml), mean +/- sd")
    ax.set_title("pouring: the drink per fill level")
    ax.legend(fontsize=7)
    ax = axes[1]
    ref = returns.get("teacher")
    if ref is None:
        ax.set_axis_off()
        return
    tl = np.array([r["left_at_return_ml"] for r in ref])
    for m, rows in returns.items():
        if m == "teacher":
            continue
        both = [(t["left_at_return_ml"], r["left_at_return_ml"]) for t, r in zip(ref, rows)
                if t["outcome"] in RETURNED and r["outcome"] in RETURNED]
        ax.plot([b[0] for b in both], [b[1] for b in both], "o", ms=4, label=f"{m} ({len(both)} of {len(rows)} back)")
    lim = [min(60.0, float(tl.min())), max(140.0, float(tl.max()))]
    ax.plot(lim, lim, "k:", lw=1, label="as the teacher")
    ax.set_xlabel("left the bottle when the teacher turns back (ml)")
    ax.set_ylabel("left when the model turns back (ml)")
    ax.set_title("pouring's return decision, same drinks (both back)")
    ax.legend(fontsize=7)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ball", nargs=3, action="append", default=[], metavar=("CASE", "LABEL", "FILE"))
    ap.add_argument("--pour", nargs=2, action="append", default=[], metavar=("LABEL", "FILE"))
    ap.add_argument("--returns", nargs=2, action="append", default=[], metavar=("LABEL", "FILE"))
    ap.add_argument("--reference", default="GMRa", help="the model the others are paired against (default GMRa)")
    ap.add_argument("--figures", default=None, metavar="PREFIX", help="write PREFIX_ball_in_box.png and PREFIX_pouring.png")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of the tables")
    args = ap.parse_args(argv)
    try:
        ball: dict[str, dict] = {}
        for case, label, path in args.ball:
            ball.setdefault(case, {})[label] = load(path)
        returns = {m: load_lines(p) for m, p in args.returns}
        doc = {"reference": args.reference, "ball": {c: ball_case(r, args.reference) for c, r in ball.items()},
               "pouring": pour_case({m: load(p) for m, p in args.pour}, args.reference) if args.pour else {},
               "returns": returns_case(returns) if returns else {}}
    except (OSError, ValueError, KeyError) as e:
        print(f"multimap_closed_loop.py: {e}", file=sys.stderr)
        return 2
    if args.figures:
        from forcelfd.figures import figure

        if doc["ball"]:
            with figure(f"{args.figures}_ball_in_box.png", (5.5 * len(doc["ball"]), 3.8), 1, len(doc["ball"]),
                        squeeze=False) as axes:
                plot_ball(axes[0], doc["ball"])
        if doc["pouring"]:
            with figure(f"{args.figures}_pouring.png", (11, 4), 1, 2) as axes:
                plot_pouring(axes, doc["pouring"], returns)
    print(json.dumps(doc, indent=1) if args.json else tables(doc, args.reference))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
