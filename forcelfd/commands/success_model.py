"""``forcelfd success-model``: tell success from failure by the recorded wrist wrench.

    forcelfd success-model train replay/ --out success.json --report success_report
    forcelfd success-model evaluate replay/ --classifier forest --json
    forcelfd success-model apply success.json new_trials/ --json
    forcelfd success-model evaluate pour/ --signals wrench_base --density-kg-m3 1500 --where returned
    forcelfd success-model train hardware/ --labels labels.csv --out success.json

``train`` fits SAIL's per-time Gaussian model and a logistic classifier on labelled trial
sessions (the labels ``forcelfd replay`` recorded from simulation truth; ``--label``), scores
both by stratified k-fold cross-validation and writes the model file; ``evaluate`` only
cross-validates (``--classifier`` picks the scikit-learn model beside SAIL's); ``apply`` scores
new sessions with a model file: each trial's ``success`` then has ``source: "model"``, and a
trial that carries the label also gets its ``truth`` (``source: "simulation"``) and the
held-out AUC.  ``--density-kg-m3``: also the volume each trial's container lost, from the
change of its weight (docs/success-models.md).  ``--labels``: labels measured after the
trials (a CSV by session and demo), for hardware sessions that recorded none.
"""

from __future__ import annotations

import math
from pathlib import Path

from ..errors import ConfigError, DataError

HELP = "success models: tell success from failure by the recorded force (train, evaluate, apply)"
ACTIONS = ("train", "evaluate", "apply")


def add_arguments(p) -> None:
    p.add_argument("action", choices=ACTIONS, help="train a model file, cross-validate only, or apply a model file")
    p.add_argument("paths", nargs="+", metavar="PATH",
                   help="session files or folders (apply: the model file first, then the sessions)")
    p.add_argument("--signals", default="wrench_ext",
                   help="features: wrench_ext (sensor axes, default), wrench_base (base axes) or both, comma separated")
    p.add_argument("--samples", type=int, default=50, help="points per feature of a time-normalised trial (default 50)")
    p.add_argument("--window-s", type=float, default=None, metavar="S",
                   help="train/evaluate: only each trial's last S seconds, aligned to its end (default: the whole "
                        "trial, SAIL's time normalisation; docs/success-models.md)")
    p.add_argument("--tare", action="store_true",
                   help="train/evaluate: subtract each signal's mean at rest before the trial (0.05-0.3 s), as a "
                        "sensor tared then: what changed, whatever the container held (default: as recorded, SAIL)")
    p.add_argument("--axes", default=None, metavar="AXES",
                   help="train/evaluate: only these wrench axes of each signal, comma separated (e.g. Fz: a "
                        "pour's weight alone; default: all six, SAIL)")
    p.add_argument("--label", default="success",
                   help="the trial label that says success: KEY (boolean, default success) or KEY=LO:HI")
    p.add_argument("--score", default="two-sided", choices=["two-sided", "cdf"],
                   help="eq. 4's per-point probability: two-sided tail (default) or the printed Phi(z)")
    p.add_argument("--folds", type=int, default=5, help="stratified cross-validation folds (default 5)")
    p.add_argument("--classifier", default="logistic", choices=["logistic", "forest"],
                   help="evaluate: the scikit-learn classifier beside SAIL's model (default logistic)")
    p.add_argument("--by", default="gaussian", choices=["gaussian", "logistic"],
                   help="apply: which model decides success (default gaussian, SAIL's)")
    p.add_argument("--density-kg-m3", type=float, default=None,
                   help="also estimate each trial's lost volume from its weight change, at this density")
    p.add_argument("--volume-truth", default="poured_ml",
                   help="the label(s) to compare the volume with, '+'-separated (default poured_ml)")
    p.add_argument("--spill-label", default=None, metavar="KEY",
                   help="with --density-kg-m3: also learn what the pours spilled beside the glass from this label "
                        "(e.g. spilled_ml), so the volume in the glass is estimated (train: kept in the model file; "
                        "evaluate: cross-validated, and leave-one-group-out with --groups)")
    p.add_argument("--tolerance-ml", type=float, default=10.0, help="volume tolerance (default 10 ml)")
    p.add_argument("--labels", default=None, metavar="CSV",
                   help="labels measured after the trials (hardware: the ball out, the glass weighed): a CSV of "
                        "session,demo,LABEL... added to what the sessions recorded (docs/success-models.md)")
    p.add_argument("--where", default=None, help="only trials whose boolean label WHERE is true (e.g. returned)")
    p.add_argument("--label-curves", type=int, default=0, metavar="REPEATS",
                   help="evaluate: also the label-choice learning curves (informative vs least-sampled) "
                        "from this many random starts (default 0: none)")
    p.add_argument("--label-model", default="gaussian", choices=["gaussian", "logistic"],
                   help="evaluate --label-curves: the model that chooses and is scored: gaussian (SAIL's, "
                        "default) or logistic (the classifier, a departure)")
    p.add_argument("--groups", default=None, metavar="KEY",
                   help="the trial label whose values are the least-sampled choice's groups (e.g. initial_position, "
                        "fill_ml; default: every trial its own)")
    p.add_argument("--out", default="success.json", help="train: the model file (default success.json)")
    p.add_argument("--report", default=None, help="folder for the figures (ROC, where the classes differ)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing model file or report folder")


def features_from(args):
    """The :class:`forcelfd.success.Features` of a command's ``--signals``, ``--samples``,
    ``--window-s``, ``--tare`` and ``--axes`` (those it lacks at their defaults), each bad one
    named as given (also ``forcelfd explore``, before it explores)."""
    from ..success import AXES, N_SAMPLES, N_SAMPLES_RANGE, TARE_S, Features, valid_axes

    samples, window_s = getattr(args, "samples", N_SAMPLES), getattr(args, "window_s", None)
    axes_text = getattr(args, "axes", None)
    lo, hi = N_SAMPLES_RANGE
    if not lo <= samples <= hi:  # named as given
        raise ConfigError(f"--samples must be from {lo} to {hi} points per feature, got {samples}")
    if window_s is not None and not 0 < window_s < math.inf:
        raise ConfigError(f"--window-s must be a number of seconds > 0, got {window_s}")
    axes = None if axes_text is None else tuple(a.strip() for a in axes_text.split(",") if a.strip())
    if axes is not None and not valid_axes(axes):
        raise ConfigError(f"--axes takes some of {','.join(AXES)}, each once, comma separated; got {axes_text!r}")
    return Features(tuple(s.strip() for s in args.signals.split(",") if s.strip()), samples, window_s,
                    TARE_S if getattr(args, "tare", False) else None, axes)


def _select(segs, where: str | None):
    if where is None:
        return segs
    from ..success import Segments

    keep = [i for i, t in enumerate(segs.trials) if t["labels"].get(where)]
    if not keep:
        raise DataError(f"no trial has a true {where!r} label")
    return Segments(segs.X[keep], [segs.y[i] for i in keep], [segs.trials[i] for i in keep], segs.skipped)


def _task(segs) -> str | None:
    tasks = {t["labels"].get("task") for t in segs.trials}
    if len(tasks) > 1:
        raise ConfigError(f"the sessions hold trials of several tasks ({', '.join(map(str, sorted(tasks, key=str)))}); "
                          "a success model is one task's")
    return tasks.pop()


def run(args) -> int:
    from ..cli import check_outputs, print_json
    from ..success import LabelRule, SuccessModel, cross_validate, read_segments

    if args.folds < 2:
        raise ConfigError(f"--folds must be at least 2, got {args.folds}")
    if args.spill_label is not None and (args.density_kg_m3 is None or args.action == "apply"):
        raise ConfigError("--spill-label goes with --density-kg-m3, to train or evaluate "
                          "(apply uses the model file's own spill model)")
    features, rule = features_from(args), LabelRule.parse(args.label)
    paths = args.paths
    model = None
    if args.action == "apply":
        from . import refuse_given

        refuse_given(args, {"axes": None, "tare": False, "window_s": None},
                     "is the model's: apply reads its features from the model file")
        if len(paths) < 2:
            raise ConfigError("apply takes the model file and then the sessions to score")
        model = SuccessModel.load(paths[0])
        paths = paths[1:]
        features, rule = model.features, model.rule
        spill = model.spill
        if spill is not None and args.density_kg_m3 not in (None, spill.density_kg_m3):
            raise ConfigError(f"{args.paths[0]} weighs its spill model's trials at {spill.density_kg_m3:g} kg/m^3, "
                              f"not {args.density_kg_m3:g}: give --density-kg-m3 {spill.density_kg_m3:g} or leave it out")
    outputs = ([args.out] if args.action == "train" else []) + ([args.report] if args.report else [])
    check_outputs(outputs, inputs=[*args.paths, *([args.labels] if args.labels else [])], overwrite=args.overwrite)
    from ..success import read_label_table

    table = None if args.labels is None else read_label_table(args.labels)
    segs = _select(read_segments(paths, features, rule, table), args.where)
    task = _task(segs)
    weighed = None  # each trial's volumes by weight, read once
    if args.density_kg_m3 is not None:
        from ..success import trial_volumes

        weighed = trial_volumes(segs.trials, args.density_kg_m3)
    doc = {"action": args.action, "task": task, "n": len(segs.trials), "label": str(rule),
           "features": {"signals": list(features.signals), "n_samples": features.n_samples,
                        **({} if features.axes is None else {"axes": list(features.axes)})},
           "score": model.gaussian.score if model is not None else args.score, "skipped": segs.skipped}
    if args.action == "apply":
        if model.task and task and model.task != task:
            raise ConfigError(f"{args.paths[0]} is a {model.task} success model; these are {task} trials")
        doc["trials"] = model.apply(segs, args.by, volumes=weighed)  # weighed once, at the model's density
        held = [r for r in doc["trials"] if "truth" in r]
        if held and 0 < sum(r["truth"]["success"] for r in held) < len(held):
            doc["held_out"] = _held_out(held)
    else:
        y = segs.labels()
        S = segs.X[segs.labelled]
        doc |= {"labelled": int(len(y)), "successes": int(y.sum()), "failures": int((~y).sum())}
        if args.action == "train":
            model = SuccessModel.train(segs, features, rule, args.score, args.folds, args.seed, task,
                                       sorted({t["session"] for t in segs.trials}))
            doc["evaluation"] = model.evaluation
            if args.spill_label is not None:
                from ..success import SpillModel

                vols, spilled, _, _ = _spill_data(segs, args, weighed)
                model.spill = SpillModel(args.density_kg_m3, args.spill_label).fit(vols, spilled, args.seed)
                doc["spill"] = {"label": args.spill_label, "n": len(spilled), "kernel": model.spill.kernel}
            _save(model, args.out, args.overwrite)
            doc["model"] = args.out
        else:
            doc["evaluation"] = cross_validate(S, y, args.folds, args.seed, args.classifier, args.score)
            if args.label_curves:
                from ..success import label_curves

                trials = [t for t, v in zip(segs.trials, segs.y) if v is not None]
                groups = None if args.groups is None else [str(t["labels"].get(args.groups)) for t in trials]
                doc["label_curves"] = label_curves(S, y, groups, args.label_curves, 4, args.seed, args.label_model)
    applied = args.action == "apply" and model.spill is not None
    if args.density_kg_m3 is not None:
        doc["volume"] = _volumes(segs, args, weighed)
        if args.spill_label is not None and args.action == "evaluate":
            doc["volume"]["glass"] = _glass_cv(segs, args, weighed)
        elif applied:  # the weight alone, and beside it the model's glass
            doc["volume"]["applied"] = _applied_volumes(doc["trials"], segs, args)
    elif applied:
        doc["volume"] = _applied_volumes(doc["trials"], segs, args)
    if args.report:
        _report(args.report, doc, model, features, segs)
    if args.json:
        print_json(doc)
    else:
        _print(doc)
    return 0


def _held_out(rows: list[dict]) -> dict:
    import numpy as np

    from ..success import roc_figures

    y = np.array([r["truth"]["success"] for r in rows])
    return {"gaussian": roc_figures(y, [r["gaussian_score"] for r in rows], 0.0),
            "logistic": roc_figures(y, [r["logistic_p"] for r in rows], 0.5)}


def _save(model, out: str, overwrite: bool) -> None:
    from ..session import OutputFile

    with OutputFile(Path(out), overwrite=overwrite, error=ConfigError) as reserved:
        model.save(reserved.part)


def _truth_keys(args) -> list[str]:
    return [k.strip() for k in args.volume_truth.split("+") if k.strip()]


def _truth(labels: dict, keys: list[str]) -> float | None:
    return float(sum(labels[k] for k in keys)) if all(labels.get(k) is not None for k in keys) else None


def _volumes(segs, args, weighed: list[dict]) -> dict:
    """Each trial's volume lost by weight against the truth labels: errors, and how many lie
    within the tolerance (with the exact interval)."""
    from ..success import within_tolerance

    keys = _truth_keys(args)
    rows = []
    for tr, est in zip(segs.trials, weighed):
        row = {"session": tr["session"], "demo": tr["demo"], **{k: round(v, 2) for k, v in est.items()}}
        truth = _truth(tr["labels"], keys)
        if truth is not None:
            row["truth_ml"] = truth
            row["error_ml"] = round(est["lost_ml"] - truth, 2)
        rows.append(row)
    return {"density_kg_m3": args.density_kg_m3, "truth": "+".join(keys), "tolerance_ml": args.tolerance_ml,
            "trials": rows} | within_tolerance([r["error_ml"] for r in rows if "error_ml" in r], args.tolerance_ml)


def _spill_data(segs, args, weighed: list[dict]):
    """The trials that carry the spill label: their volumes by weight, spills, glass truths
    (None where a trial has none) and labels."""
    keys = _truth_keys(args)
    keep = [i for i, t in enumerate(segs.trials) if t["labels"].get(args.spill_label) is not None]
    if len(keep) < 3:
        raise DataError(f"{len(keep)} trials carry a {args.spill_label!r} label; a spill model needs at least 3")
    labels = [segs.trials[i]["labels"] for i in keep]
    return ([weighed[i] for i in keep], [float(lab[args.spill_label]) for lab in labels],
            [_truth(lab, keys) for lab in labels], labels)


def _glass_cv(segs, args, weighed: list[dict]) -> dict:
    """The glass estimate (weight less the learned spill) out of fold against the truth."""
    from ..success import cross_validate_glass

    vols, spilled, truth, labels = _spill_data(segs, args, weighed)
    if any(v is None for v in truth):
        raise DataError(f"every trial with a {args.spill_label!r} label needs the truth {args.volume_truth!r}")
    out = {"spill_label": args.spill_label, "truth": args.volume_truth,
           "kfold": cross_validate_glass(vols, spilled, truth, args.density_kg_m3, args.tolerance_ml,
                                         args.folds, args.seed)}
    if args.groups is not None:
        out["leave_one_group_out"] = cross_validate_glass(
            vols, spilled, truth, args.density_kg_m3, args.tolerance_ml, args.folds, args.seed,
            groups=[lab.get(args.groups) for lab in labels]) | {"groups": args.groups}
    for v in (out["kfold"], out.get("leave_one_group_out")):
        if v is not None:
            v.pop("glass_ml")
    return out


def _applied_volumes(rows: list[dict], segs, args) -> dict:
    """The model's glass estimates of applied trials against their truth, where they carry it."""
    from ..success import within_tolerance

    keys = _truth_keys(args)
    errs = []
    for r, tr in zip(rows, segs.trials):
        truth = _truth(tr["labels"], keys)
        if r.get("volume") is not None and truth is not None:
            r["volume"]["truth_ml"] = truth
            r["volume"]["error_ml"] = r["volume"]["glass_ml"] - truth
            errs.append(r["volume"]["error_ml"])
    return {"estimate": "glass_ml", "truth": "+".join(keys), "tolerance_ml": args.tolerance_ml} | within_tolerance(
        errs, args.tolerance_ml)


def _report(folder: str, doc: dict, model, features, segs) -> None:
    from ..figures import figure
    from ..success import TimeGaussianModel, plot_roc, plot_separation

    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    ev = doc.get("evaluation") or doc.get("held_out")
    if ev:
        with figure(out / "roc.png", (4.5, 4.2)) as ax:
            plot_roc(ax, ev, "" if "evaluation" in doc else "success model on held-out trials")
    gauss = model.gaussian if model is not None else None
    if gauss is None and segs.labelled.sum() >= 4:
        gauss = TimeGaussianModel(features.n_samples, doc.get("score", "two-sided")).fit(segs.X[segs.labelled],
                                                                                        segs.labels())
    if doc.get("label_curves"):
        from ..success import plot_label_curves

        with figure(out / "label_curves.png", (5.0, 3.8)) as ax:
            plot_label_curves(ax, doc["label_curves"])
    if gauss is not None:
        with figure(out / "separation.png", (6.0, 3.6)) as ax:
            plot_separation(ax, gauss, features.names)


def _print(doc: dict) -> None:
    print(f"success-model {doc['action']}: {doc['task']}, {doc['n']} trials, label {doc['label']}, "
          f"features {'+'.join(doc['features']['signals'])} x {doc['features']['n_samples']}")
    for title, ev in (("cross-validated", doc.get("evaluation")), ("held out", doc.get("held_out"))):
        if not ev:
            continue
        extra = f", {ev['folds']} folds, {ev['successes']} successes / {ev['failures']} failures" if "folds" in ev else ""
        print(f"  {title}{extra}:")
        for name, v in ev.items():
            if isinstance(v, dict) and "auc" in v:
                lo, hi = v["auc_ci95"]
                alo, ahi = v["accuracy_ci95"]
                print(f"    {name:9s} AUC {v['auc']:.3f} ({lo:.3f}-{hi:.3f})   accuracy {v['correct']}/{v['n']} "
                      f"({100 * alo:.0f}-{100 * ahi:.0f} %)")
    lc = doc.get("label_curves")
    if lc:
        print(f"  label choice by the {lc.get('model', 'gaussian')} model, {lc['repeats']} random starts of "
              f"{lc['n_start']} labels, pool {lc['pool']}:")
        for k in ("informative", "least-sampled"):
            c = lc[k]
            print(f"    {k:13s} mean accuracy over the curve {c['area_mean']:.3f}; at 4/8/16 labels "
                  + "/".join(f"{m:.3f}" for n, m in zip(c["labels"], c["mean"]) if n in (4, 8, 16))
                  + f"; reaches {lc['goal_accuracy']:.3f} (least-sampled, every label) at {c['labels_to_goal']} labels, "
                  f"{lc['best_accuracy']:.3f} (least-sampled's best) at {c['labels_to_best']}")
        if lc["test"]:
            print(f"    {lc['test']['test']}: p = {lc['test']['p']:.3g}")
    if "trials" in doc:
        ok = sum(r["success"] for r in doc["trials"])
        print(f"  scored by the model ({doc['trials'][0]['by']}): {ok}/{len(doc['trials'])} successes")
    v = doc.get("volume")
    if v and "n" in v:
        what = "glass (weight less the learned spill)" if v.get("estimate") == "glass_ml" else "volume by weight"
        print(f"  {what} vs {v['truth']}: {_within_text(v)}")
    a = (v or {}).get("applied")
    if a and "n" in a:
        print(f"  glass (weight less the learned spill) vs {a['truth']}: {_within_text(a)}")
    for split in ("kfold", "leave_one_group_out"):
        g = (v or {}).get("glass", {}).get(split)
        if g:
            print(f"  glass (weight less the learned spill), {g['split']}"
                  + (f" by {g['groups']}" if "groups" in g else "") + f" vs {v['glass']['truth']}: {_within_text(g)}")
    if doc.get("model"):
        print(f"  model: {doc['model']}")


def _within_text(v: dict) -> str:
    lo, hi = v["within_ci95"]
    return (f"{v['within']}/{v['n']} within +/-{v['tolerance_ml']:g} ml ({100 * lo:.0f}-{100 * hi:.0f} %), "
            f"error {v['mean_error_ml']:+.1f} +/- {v['sd_error_ml'] or 0:.1f} ml")
