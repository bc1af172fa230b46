"""``forcelfd explore``: SAIL's perturb, simulate, select, execute, label from one demonstration.

    forcelfd explore sessions/demos.mcap --demo 12 --out explore/
    forcelfd explore demos.mcap --demo 12 --perturbations 100 --execute all --jobs 2 --json

Keyframes of the demonstration are perturbed (1 to K - 1 of them, a rotation about or a
translation along a base axis, ranges scaled to the demonstration), each perturbation is
simulated physics-only and ranked by SAIL's value score (alpha 0.3), the top 25 % (or all,
``--execute all``) are executed in closed loop through the 1 kHz loop and recorded in
``OUT/executions`` with their simulation-truth labels.  ``OUT`` gets ``results.json``,
``report.md``, ``fig4.png`` (action against effect distance, top 25 % marked) and, when the
executions hold two successes and two failures or more, the success model's cross-validated
``roc.png`` and the label-choice ``label_curves.png`` (docs/success-models.md).
"""

from __future__ import annotations

from pathlib import Path

from ..errors import ConfigError, DataError
from . import add_jobs_argument, add_task_argument

HELP = "SAIL: perturb a demonstration's keyframes, simulate, keep the top quarter, execute and label"


def add_arguments(p) -> None:
    p.add_argument("session", help="session file holding the demonstration")
    p.add_argument("--demo", type=int, default=0, help="the demonstration's index in the session (default 0)")
    add_task_argument(p)
    p.add_argument("--keyframes", type=int, default=5, help="keyframes K of the demonstration (default 5)")
    p.add_argument("--perturbations", type=int, default=40, help="perturbations N simulated (default 40, SAIL's)")
    p.add_argument("--alpha", type=float, default=0.3, help="value score weight of the action distance (default 0.3)")
    p.add_argument("--keep", type=float, default=0.25, help="fraction kept by value score (default 0.25)")
    p.add_argument("--rot-rad", type=float, default=None, help="rotation range (default: the demonstration's largest)")
    p.add_argument("--trans-m", type=float, default=None,
                   help="translation range (default: the demonstration's largest, at least 0.01 m)")
    p.add_argument("--hold-s", type=float, default=1.5, help="hold the last keyframe this long (default 1.5 s)")
    p.add_argument("--execute", default="top", choices=["top", "all", "none"],
                   help="execute in closed loop the top fraction (default), all, or none")
    p.add_argument("--signals", default="wrench_ext", help="success model features (default wrench_ext)")
    p.add_argument("--tare", action="store_true",
                   help="the success model's signals tared at rest before each execution (as forcelfd success-model)")
    p.add_argument("--axes", default=None, metavar="AXES",
                   help="the success model's wrench axes, comma separated (e.g. Fz: a drink's weight; default all six)")
    p.add_argument("--repeats", type=int, default=20, help="random starts of the label-choice curves (default 20)")
    p.add_argument("--payload", help="payload file of the container (default: identified once into OUT)")
    p.add_argument("--out", default="explore", help="output folder (default explore/; new or empty)")
    p.add_argument("--overwrite", action="store_true", help="write into an --out folder that holds files")
    add_jobs_argument(p, 1, "parallel simulations and executions")


def run(args) -> int:
    from ..app.explore import ExploreConfig, explore
    from ..cli import check_outputs, print_json
    from ..jsonio import json_default

    if args.repeats < 1:
        raise ConfigError(f"--repeats must be at least 1, got {args.repeats}")
    config = ExploreConfig(task=args.task, keyframes=args.keyframes, perturbations=args.perturbations,
                           alpha=args.alpha, keep=args.keep, rot_rad=args.rot_rad, trans_m=args.trans_m,
                           hold_s=args.hold_s, execute=args.execute)
    from .success_model import features_from

    feats = features_from(args)  # a bad --signals or --axes before the exploration, not after it
    check_outputs([args.out], inputs=[args.session, args.payload], overwrite=args.overwrite)
    out = Path(args.out)  # made by explore() once the demonstration reads
    doc = explore(args.session, args.demo, out, config, seed=args.seed, jobs=args.jobs, progress=not args.json,
                  payload=args.payload, overwrite=args.overwrite)
    doc["success_model"] = _success_model(out, doc, args, feats)
    import json

    (out / "results.json").write_text(json.dumps(doc, default=json_default) + "\n")
    _figures(out, doc)
    _report(out, doc)
    summary = _summary(doc)
    if args.json:
        print_json(summary)
    else:
        print((out / "report.md").read_text())
    return 0


def _success_model(out: Path, doc: dict, args, feats) -> dict | None:
    """Cross-validated success model and label-choice curves over the executions."""
    from ..success import LabelRule, cross_validate, label_curves, read_segments

    ex = doc.get("executions") or []
    k = sum(bool(r["success"]) for r in ex)
    if min(k, len(ex) - k) < 2:
        return {"note": f"{k} successes and {len(ex) - k} failures among {len(ex)} executions: "
                        "a success model needs two of each"}
    segs = read_segments([out / "executions"], feats, LabelRule())
    S, y = segs.X[segs.labelled], segs.labels()
    cv = cross_validate(S, y, 5, args.seed)
    res = {"evaluation": cv}
    try:
        res["label_curves"] = label_curves(S, y, None, args.repeats, 4, args.seed)
    except DataError as err:
        res["label_curves"] = {"note": str(err)}
    return res


def _figures(out: Path, doc: dict) -> None:
    import numpy as np

    from ..figures import figure
    from ..success import plot_label_curves, plot_roc

    rows = doc["perturbations"]
    a = np.array([r["d_a0"] for r in rows])
    e = np.array([r["d_e0"] for r in rows])
    top = np.array([r["top"] for r in rows])
    with figure(out / "fig4.png", (5.0, 4.2)) as ax:
        ax.scatter(a[~top], e[~top], s=14, color="0.35", label="perturbations")
        ax.scatter(a[top], e[top], s=18, color="tab:blue", label=f"top {100 * doc['config']['keep']:.0f} % by psi")
        ax.set_xlabel("action distance d_a (normalised)")
        ax.set_ylabel("effect distance d_e (normalised)")
        sp = doc["spearman"]
        ax.set_title(f"{len(rows)} simulated perturbations (Spearman rho {sp['rho']:.2f}, p {sp['p']:.2g})", fontsize=9)
        ax.legend(fontsize=8)
    sm = doc.get("success_model") or {}
    if "evaluation" in sm:
        with figure(out / "roc.png", (4.5, 4.2)) as ax:
            plot_roc(ax, sm["evaluation"], "success model on the executions, 5-fold CV")
    if "mean" in (sm.get("label_curves") or {}).get("informative", {}):
        with figure(out / "label_curves.png", (5.0, 3.8)) as ax:
            plot_label_curves(ax, sm["label_curves"])


def _summary(doc: dict) -> dict:
    ex = doc.get("executions") or []
    sm = doc.get("success_model") or {}
    out = {k: doc[k] for k in ("task", "session", "demo", "start", "seed", "ranges", "spearman", "original")}
    rows = doc["perturbations"]
    top = [r for r in rows if r["top"]]
    out |= {"perturbations": len(rows), "kept": len(top),
            "sim_success": {"all": sum(bool(r["sim_success"]) for r in rows), "kept": sum(bool(r["sim_success"]) for r in top)},
            "executions": len(ex), "executed_success": sum(bool(r["success"]) for r in ex)}
    if ex:
        by = {r["perturbation_index"]: r for r in ex}
        kept = [by[r["index"]] for r in top if r["index"] in by]
        rest = [by[r["index"]] for r in rows if not r["top"] and r["index"] in by]
        out["executed_success_kept"] = [sum(bool(r["success"]) for r in kept), len(kept)]
        out["executed_success_rest"] = [sum(bool(r["success"]) for r in rest), len(rest)]
    if "evaluation" in sm:
        out["success_model"] = {k: {kk: v[kk] for kk in ("auc", "auc_ci95", "accuracy", "correct", "n")}
                                for k, v in sm["evaluation"].items() if isinstance(v, dict) and "auc" in v}
    elif sm:
        out["success_model"] = sm
    lc = sm.get("label_curves") or {}
    if "informative" in lc:
        out["label_curves"] = {s: {k: lc[s][k] for k in ("area_mean", "labels_to_goal")} for s in ("informative", "least-sampled")}
        out["label_curves"] |= {"goal_accuracy": lc["goal_accuracy"], "test": lc["test"], "repeats": lc["repeats"]}
    return out


def _report(out: Path, doc: dict) -> None:
    from ..stats import interval

    s = _summary(doc)
    lines = [f"# forcelfd explore: {s['task']}, demonstration {s['demo']} of {s['session']}", "",
             f"Start {s['start']}, seed {s['seed']}; ranges: rotation {s['ranges']['rot_rad']:.4f} rad, "
             f"translation {s['ranges']['trans_m']:.4f} m.", "",
             f"- {s['perturbations']} perturbations simulated; the top {s['kept']} by psi kept (`fig4.png`). "
             f"Spearman rho(d_a, d_e) = {s['spearman']['rho']:.2f} (p = {s['spearman']['p']:.2g}, n = {s['spearman']['n']}).",
             (f"- succeeded in simulation: {s['sim_success']['all']}/{s['perturbations']} perturbations, "
              f"{s['sim_success']['kept']}/{s['kept']} of the kept ones; the original: {s['original']['success']}."
              if s["original"]["success"] is not None else
              "- the physics-only simulation does not score this task (its trial runner decides with a controller "
              "acting): only the effect distance ranks it.")]
    if s["executions"]:
        for name in ("kept", "rest"):
            k, n = s[f"executed_success_{name}"]
            if n:
                lo, hi = interval(k, n)
                lines.append(f"- executed in closed loop, {name}: {k}/{n} successes (95 % interval "
                             f"{100 * lo:.0f}-{100 * hi:.0f} %)")
    sm = s.get("success_model")
    if sm and "note" not in sm:
        for name, v in sm.items():
            lines.append(f"- success model ({name}) over the executions, 5-fold CV: AUC {v['auc']:.3f} "
                         f"({v['auc_ci95'][0]:.3f}-{v['auc_ci95'][1]:.3f}), accuracy {v['correct']}/{v['n']} (`roc.png`)")
    elif sm:
        lines.append(f"- success model: {sm['note']}")
    lc = s.get("label_curves")
    if lc:
        t = lc["test"]
        lines.append(f"- label choice over {lc['repeats']} random starts (`label_curves.png`): mean accuracy over the "
                     f"curve informative {lc['informative']['area_mean']:.3f}, least-sampled "
                     f"{lc['least-sampled']['area_mean']:.3f}; labels to reach the least-sampled final "
                     f"{lc['goal_accuracy']:.3f}: informative {lc['informative']['labels_to_goal']}, least-sampled "
                     f"{lc['least-sampled']['labels_to_goal']}"
                     + (f"; Wilcoxon p = {t['p']:.3g}" if t else ""))
    (out / "report.md").write_text("\n".join(lines) + "\n")
