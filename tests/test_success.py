"""Success models (forcelfd.success) on known synthetic truths, against scikit-learn."""

import numpy as np
import pytest

from forcelfd.errors import DataError
from forcelfd.success import (Features, LabelRule, SuccessModel, TimeGaussianModel, cross_validate, make_classifier,
                              read_segments, time_normalise, weight_change_ml)

N, D = 50, 3
WINDOW = range(30, 40)  # normalised time 0.6-0.8: where the classes differ


def raw_trials(rng, n_trials, shift, feature=1):
    """Trials of different lengths (200-800 samples); the successes (every other one) carry
    ``shift`` on ``feature`` over normalised time 0.6-0.8."""
    X, y = [], []
    for i in range(n_trials):
        T = int(rng.integers(200, 800))
        x = rng.normal(size=(T, D))
        ok = i % 2 == 0
        if ok:
            t = np.arange(T) / T
            x[(t >= 0.6) & (t < 0.8), feature] += shift
        X.append(x)
        y.append(ok)
    return X, np.array(y)


def segments(X):
    return np.array([time_normalise(x, N) for x in X])


def test_time_normalise_is_the_mean_of_equal_bins():
    T = 1000
    ramp = np.arange(T, dtype=float)[:, None]
    S = time_normalise(ramp, 50)
    assert S.shape == (50, 1)
    assert np.allclose(S[:, 0], np.arange(50) * 20 + 9.5)  # each bin of 20 samples: its mean
    assert np.allclose(time_normalise(np.full((137, 2), 3.0), 50), 3.0)
    with pytest.raises(DataError):
        time_normalise(np.zeros((49, 6)), 50)


def test_separable_classes_give_auc_near_one_and_the_discriminative_time(rng):
    X, y = raw_trials(rng, 40, shift=3.0)
    S = segments(X)
    cv = cross_validate(S, y, folds=5, seed=1)
    assert cv["folds"] == 5 and cv["n"] == 40
    assert cv["gaussian"]["auc"] >= 0.97 and cv["logistic"]["auc"] >= 0.95
    assert cv["gaussian"]["accuracy"] >= 0.9
    sep = TimeGaussianModel(N).fit(S, y).separation()
    t, f = np.unravel_index(np.argmax(sep), sep.shape)
    assert f == 1 and t in WINDOW
    inside = sep[list(WINDOW), 1].mean()
    outside = np.delete(sep[:, 1], list(WINDOW)).mean()
    assert inside > 5 * outside  # located: the window stands out of the rest


def test_identical_classes_give_auc_near_one_half():
    aucs = {"gaussian": [], "logistic": []}
    for seed in range(5):
        X, y = raw_trials(np.random.default_rng(seed), 40, shift=0.0)
        cv = cross_validate(segments(X), y, folds=5, seed=seed)
        for k in aucs:
            aucs[k].append(cv[k]["auc"])
    # null AUC of 20 against 20: sd about 0.09 per run, 0.04 over five
    for k, v in aucs.items():
        assert abs(np.mean(v) - 0.5) < 0.15, (k, v)


def test_in_class_samples_average_one_half_under_their_own_model(rng):
    """The two-sided reading of eq. 4: an in-class sample's tail probability is uniform, so
    its mean is 0.5 (the paper reports 0.488 for success samples)."""
    S = rng.normal(size=(4000, 10, 2))
    y = np.arange(4000) % 2 == 0
    S[y] += 4.0
    m = TimeGaussianModel(10).fit(S, y)
    fresh = rng.normal(size=(2000, 10, 2)) + 4.0
    p = m.class_probabilities(fresh)
    assert abs(p[:, 1].mean() - 0.5) < 0.01
    assert p[:, 0].mean() < 0.01  # far from the failures
    cdf = TimeGaussianModel(10, score="cdf").fit(S, y).class_probabilities(fresh)
    assert abs(cdf[:, 1].mean() - 0.5) < 0.01 and cdf[:, 0].mean() > 0.99  # the printed Phi(z): one-sided


def test_saved_model_reproduces_scikit_learn_and_refuses_a_changed_file(rng, tmp_path):
    X, y = raw_trials(rng, 30, shift=2.0)
    S = segments(X)
    from forcelfd.success import Segments

    segs = Segments(S, list(y), [{"session": "s", "demo": i, "labels": {"success": bool(v)}} for i, v in enumerate(y)])
    model = SuccessModel.train(segs, Features(n_samples=N), LabelRule(), seed=3)
    ref = make_classifier("logistic", 3).fit(S.reshape(len(S), -1), y)
    assert np.allclose(model.logistic_scores(S), ref.decision_function(S.reshape(len(S), -1)), atol=1e-9)
    rows = model.apply(segs)
    assert all(r["source"] == "model" and r["truth"]["source"] == "simulation" for r in rows)
    assert np.mean([r["success"] == r["truth"]["success"] for r in rows]) >= 0.9
    d = model.to_dict()
    assert d["evaluation"]["gaussian"]["auc"] > 0.9
    p = tmp_path / "m.json"
    p.write_text(__import__("json").dumps(d).replace('"score": "two-sided"', '"score": "cdf"'))
    with pytest.raises(DataError, match="checksum"):
        SuccessModel.load(p)


def test_label_rules():
    assert LabelRule.parse("success").of({"success": True}) is True
    r = LabelRule.parse("poured_ml=85:115")
    assert r.of({"poured_ml": 99.0}) and not r.of({"poured_ml": 120.0}) and r.of({}) is None
    assert str(r) == "poured_ml=85:115"


def test_weight_change_is_the_lost_volume():
    g, rho = 9.81, 1500.0
    t = np.arange(0, 8, 1e-3)
    m0, m1 = 0.6, 0.45  # kg: 400 ml, then 300 ml at 1500 kg/m^3
    mass = np.where(t < 2, m0, np.where(t > 6, m1, m0 + (m1 - m0) * (t - 2) / 4))
    force = -mass * g + np.random.default_rng(0).normal(0, 0.01, len(t))
    v = weight_change_ml(force, t, rho)
    assert v["start_ml"] == pytest.approx(400, abs=0.5) and v["lost_ml"] == pytest.approx(100, abs=0.5)


def _success_model(capsys, *args):
    """``forcelfd success-model ARGS``: (exit code, stdout, stderr)."""
    from forcelfd.cli import main

    code = main(["success-model", *args])
    out, err = capsys.readouterr()
    return code, out, err


def _write_session(path, rng, n_demos, shift, offset_sd=0.0):
    """A session of short synthetic trials through the real writer: successes (even demos)
    carry ``shift`` N on Fz over normalised time 0.6-0.8; each trial's wrench is offset by a
    constant drawn with ``offset_sd`` (what a container held at its start)."""
    from forcelfd.session import SessionReader, SessionWriter, new_record

    w = SessionWriter(path, {"task": {"name": "synthetic"}}, block=True)
    t_ns = 0
    for i in range(n_demos):
        T = int(rng.integers(300, 500))
        recs = new_record(T)
        recs["demo"] = i
        recs["t_ns"] = t_ns + np.arange(T) * 1_000_000
        wr = rng.normal(0, 0.1, size=(T, 6)) + rng.normal(0, offset_sd, size=6)
        if i % 2 == 0:
            wr[int(0.6 * T):int(0.8 * T), 2] += shift
        recs["wrench_ext"] = wr
        w.event("demo_start", t_ns=int(recs["t_ns"][0]), demo=i)
        for r in recs:
            w.put(r)
        w.event("demo_end", t_ns=int(recs["t_ns"][-1]), demo=i, success=i % 2 == 0)
        t_ns = int(recs["t_ns"][-1]) + 1_000_000
    w.close()
    return SessionReader(path)


def test_segments_from_sessions_and_the_command(tmp_path, capsys, monkeypatch):
    import json


    rng = np.random.default_rng(4)
    _write_session(tmp_path / "a.mcap", rng, 16, 0.5)
    _write_session(tmp_path / "b.mcap", rng, 8, 0.5)
    segs = read_segments([tmp_path / "a.mcap"])
    assert segs.X.shape == (16, 50, 6) and segs.labels().sum() == 8
    monkeypatch.chdir(tmp_path)

    def cli(*args):
        return _success_model(capsys, *args)

    code, out, err = cli("train", "a.mcap", "--out", "m.json", "--json", "--report", "rep")
    assert code == 0, err
    doc = json.loads(out)
    # 10 informative points of 300: eq. 4's mean over points dilutes them, the classifier weighs them
    assert doc["evaluation"]["logistic"]["auc"] >= 0.95 and doc["evaluation"]["gaussian"]["auc"] >= 0.8
    assert doc["n"] == 16
    assert (tmp_path / "rep" / "roc.png").exists()
    code, _, err = cli("train", "a.mcap", "--out", "m.json")
    assert code != 0 and "--overwrite" in err and len(err.strip().splitlines()) == 1
    code, out, err = cli("apply", "m.json", "b.mcap", "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert len(doc["trials"]) == 8 and all(t["source"] == "model" for t in doc["trials"])
    assert doc["held_out"]["logistic"]["auc"] >= 0.9  # held out: never trained on
    code, out, err = cli("evaluate", "a.mcap", "b.mcap", "--json", "--classifier", "forest")
    assert code == 0, err
    assert json.loads(out)["evaluation"]["forest"]["n"] == 24
    code, _, err = cli("apply", "a.mcap", "b.mcap")
    assert code != 0 and len(err.strip().splitlines()) == 1


def test_volume_by_weight_matches_the_simulation_on_a_recorded_drink(tmp_path):
    """One drink of the scripted teacher through the 1 kHz loop: the weight change of the
    recorded wrench against the simulator's poured + spilled volume and its fill level."""
    from forcelfd.app.replay import ControllerSpec, ReplayConfig, TrialSpec, run_trial
    from forcelfd.session import SessionReader
    from forcelfd.success import demo_weight_change_ml
    from forcelfd.tasks.pouring import FluidConfig

    out = tmp_path / "drink.mcap"
    r = run_trial(TrialSpec(ControllerSpec("teacher"), 300.0, seed=3, config=ReplayConfig(task="pouring"), out=str(out)))
    demo = SessionReader(out).demos[0]
    v = demo_weight_change_ml(demo, FluidConfig().bulk_density_kg_m3)
    assert r["poured_ml"] > 50
    assert v["start_ml"] == pytest.approx(r["fill_ml"], abs=5.0)
    assert v["lost_ml"] == pytest.approx(r["poured_ml"] + r["spilled_ml"], abs=5.0)


def test_label_curves_run_to_the_full_pool(rng):
    from forcelfd.success import label_curve, label_curves

    X, y = raw_trials(rng, 24, shift=3.0)
    S = segments(X)
    full = (TimeGaussianModel(N).fit(S, y).predict(S) == y).mean()
    for strategy in ("informative", "least-sampled"):
        c = label_curve(S, y, strategy, groups=np.arange(24) % 3, n_start=4, seed=2)
        assert [r["labels"] for r in c] == list(range(4, 25))
        assert c[-1]["accuracy"] == pytest.approx(full)  # every label: the model fitted on the pool
        assert c == label_curve(S, y, strategy, groups=np.arange(24) % 3, n_start=4, seed=2)  # seeded
    both = label_curves(S, y, repeats=3)
    assert both["goal_accuracy"] == pytest.approx(full) and len(both["informative"]["mean"]) == 21
    ls = both["least-sampled"]
    assert both["best_accuracy"] == max(ls["mean"]) >= both["goal_accuracy"]
    assert ls["mean"][ls["labels"].index(ls["labels_to_best"])] == both["best_accuracy"]  # first reached there
    assert all(m < both["best_accuracy"] for m in ls["mean"][:ls["labels"].index(ls["labels_to_best"])])
    # the classifier as chooser and scored model (a departure): its curve ends at the classifier
    # fitted on the whole pool, and a bad model name is refused
    flat = S.reshape(len(S), -1)
    full_lr = (make_classifier("logistic").fit(flat, y).predict(flat) == y).mean()
    for strategy in ("informative", "least-sampled"):
        c = label_curve(S, y, strategy, n_start=4, seed=2, model="logistic")
        assert c[-1]["accuracy"] == pytest.approx(full_lr) and c == label_curve(S, y, strategy, n_start=4, seed=2,
                                                                                model="logistic")
    assert label_curves(S, y, repeats=2, model="logistic")["model"] == "logistic"
    with pytest.raises(Exception, match="label model"):
        label_curve(S, y, "informative", model="forest")


def test_replay_scores_its_trials_with_a_model(tmp_path, capsys):
    """forcelfd replay --success-model: each recorded trial gets a model score beside the
    simulation's success; with --no-record it is refused before any trial runs."""
    from forcelfd.cli import main
    from forcelfd.commands.replay import _model_scores

    rng = np.random.default_rng(6)
    _write_session(tmp_path / "a.mcap", rng, 16, 0.5)
    _write_session(tmp_path / "b.mcap", rng, 2, 0.5)
    segs = read_segments([tmp_path / "a.mcap"])
    model = SuccessModel.train(segs, Features(), LabelRule(), seed=0)
    model.save(tmp_path / "m.json")
    results = [{"success": True, "session": str(tmp_path / "b.mcap")}, {"success": False, "session": None}]
    _model_scores(SuccessModel.load(tmp_path / "m.json"), results)
    assert results[0]["model_score"]["source"] == "model" and results[0]["success_source"] == "simulation"
    assert "model_score" not in results[1]
    code = main(["replay", "--controller", "random", "--no-record", "--success-model", str(tmp_path / "m.json")])
    err = capsys.readouterr().err
    assert code != 0 and "--no-record" in err and len(err.strip().splitlines()) == 1


def test_a_window_takes_the_trials_last_seconds_and_the_model_keeps_it(tmp_path):
    """``Features(window_s=S)``: each segment is the time normalisation of the trial's samples
    within S of its last one (computed here from the recorded arrays), the whole trial when it
    is shorter; the model file keeps the window, and a file without it reads as SAIL's."""
    import json

    from forcelfd.success import time_normalise

    rng = np.random.default_rng(5)
    reader = _write_session(tmp_path / "a.mcap", rng, 12, 0.5)
    feats = Features(window_s=0.2)
    segs = read_segments([tmp_path / "a.mcap"], feats)
    for seg, demo in zip(segs.X, reader.demos):
        t, w = demo.array("t_ns").reshape(-1), demo.array("wrench_ext")
        assert np.allclose(seg, time_normalise(w[t >= t[-1] - 200_000_000], 50))
    longer = read_segments([tmp_path / "a.mcap"], Features(window_s=10.0))
    assert np.allclose(longer.X, read_segments([tmp_path / "a.mcap"]).X)  # shorter trials: all of them
    model = SuccessModel.train(segs, feats, LabelRule())
    model.save(tmp_path / "m.json")
    again = SuccessModel.load(tmp_path / "m.json")
    assert again.features.window_s == 0.2
    d = json.loads((tmp_path / "m.json").read_text())
    assert d["features"]["window_s"] == 0.2
    with pytest.raises(Exception, match="window"):
        Features(window_s=0.0)


def test_a_tare_removes_what_the_trial_started_with_and_the_model_keeps_it(tmp_path):
    """``Features(tare_s=(a, b))``: each signal minus its mean over a-b s from the trial's
    start (computed here from the recorded arrays).  With each trial offset by a constant of
    sd 3 N, 6x the 0.5 N that tells success, SAIL's model cannot tell them apart as recorded
    and can once tared; the model file keeps the tare, and bad windows are refused."""
    import json

    from forcelfd.success import TARE_S, cross_validate, time_normalise

    rng = np.random.default_rng(8)
    reader = _write_session(tmp_path / "a.mcap", rng, 40, 0.5, offset_sd=3.0)
    feats = Features(tare_s=TARE_S)
    segs = read_segments([tmp_path / "a.mcap"], feats)
    for seg, demo in zip(segs.X, reader.demos):
        t, w = demo.array("t_ns").reshape(-1), demo.array("wrench_ext")
        rest = (t - t[0] >= 50_000_000) & (t - t[0] < 300_000_000)
        assert np.allclose(seg, time_normalise(w - w[rest].mean(axis=0), 50))
    plain = read_segments([tmp_path / "a.mcap"])
    y = segs.labels()
    tared_auc = cross_validate(segs.X, y, seed=0)["gaussian"]["auc"]
    plain_auc = cross_validate(plain.X, y, seed=0)["gaussian"]["auc"]
    assert tared_auc >= 0.95 and plain_auc <= 0.8, (tared_auc, plain_auc)
    model = SuccessModel.train(segs, feats, LabelRule())
    model.save(tmp_path / "m.json")
    assert SuccessModel.load(tmp_path / "m.json").features.tare_s == TARE_S
    assert json.loads((tmp_path / "m.json").read_text())["features"]["tare_s"] == list(TARE_S)
    for bad in ((0.3, 0.05), (-1.0, 0.2), "soon", (0.1, float("nan"))):
        with pytest.raises(Exception, match="tare window"):
            Features(tare_s=bad)
    with pytest.raises(Exception, match="tare window"):
        read_segments([tmp_path / "a.mcap"], Features(tare_s=(5.0, 6.0)))  # past every trial's end


def test_axes_keep_those_columns_and_the_model_keeps_them(tmp_path, capsys):
    """``Features(axes=("Fz",))``: each segment is the full segment's Fz column, so the per-time
    model sees only the axis that tells success here (the five noise axes no longer dilute its
    score: cross-validated AUC 1.0 against the six axes' lower one on the same trials); the model
    file keeps the axes, the command takes ``--axes`` and refuses bad ones, and ``apply``
    refuses it (the model file has its own)."""
    import json

    from forcelfd.success import cross_validate

    _write_session(tmp_path / "a.mcap", np.random.default_rng(9), 40, 0.08)
    every = read_segments([tmp_path / "a.mcap"])
    feats = Features(axes=("Fz",))
    fz = read_segments([tmp_path / "a.mcap"], feats)
    assert fz.X.shape == (40, 50, 1) and np.array_equal(fz.X[:, :, 0], every.X[:, :, 2])
    assert feats.names == ["Fz"] and Features(("wrench_ext", "wrench_base"), axes=("Tx", "Fz")).names == \
        ["wrench_ext.Fz", "wrench_ext.Tx", "wrench_base.Fz", "wrench_base.Tx"]  # AXES order
    y = every.labels()
    auc_fz, auc_all = (cross_validate(S.X, y, seed=0)["gaussian"]["auc"] for S in (fz, every))
    assert auc_fz == 1.0 and auc_all < auc_fz, (auc_fz, auc_all)
    model = SuccessModel.train(fz, feats, LabelRule())
    model.save(tmp_path / "m.json")
    assert SuccessModel.load(tmp_path / "m.json").features.axes == ("Fz",)
    assert json.loads((tmp_path / "m.json").read_text())["features"]["axes"] == ["Fz"]
    for bad in ((), ("Fw",), ("Fz", "Fz")):
        with pytest.raises(Exception, match="axes"):
            Features(axes=bad)
    code, out, _ = _success_model(capsys, "evaluate", str(tmp_path / "a.mcap"), "--axes", "Fz", "--json")
    assert code == 0 and json.loads(out)["features"]["axes"] == ["Fz"]
    for args, message in ((["evaluate", str(tmp_path / "a.mcap"), "--axes", "Fz,Q"], "--axes takes some of"),
                          (["apply", str(tmp_path / "m.json"), str(tmp_path / "a.mcap"), "--axes", "Fz"],
                           "--axes is the model's")):
        code, _, err = _success_model(capsys, *args)
        assert code == 2 and len(err.strip().splitlines()) == 1 and message in err, err


def _spill_truth(start_ml):
    """A known spill law: none from a full container, a bump of 12 ml around 220 ml."""
    return 12.0 * np.exp(-0.5 * ((np.asarray(start_ml) - 220.0) / 60.0) ** 2)


def test_a_spill_model_recovers_a_known_spill_law_and_its_file_predicts_the_same(rng):
    """SpillModel on weight-change volumes whose spill follows a known function of the fill:
    held-out fills (never trained on, between the trained ones) get the spill within 1 ml, the
    glass is what left less the spill, and the dict round trip predicts bit for bit."""
    from forcelfd.success import SpillModel

    def volumes(starts):
        lost = 100.0 + rng.normal(0, 3, len(starts))
        return [{"start_ml": s, "end_ml": s - l, "lost_ml": l} for s, l in zip(starts, lost)]

    train = volumes(np.repeat([120.0, 200.0, 300.0, 400.0, 500.0], 8) + rng.normal(0, 2, 40))
    spilled = _spill_truth([v["start_ml"] for v in train]) + rng.normal(0, 0.2, 40)
    model = SpillModel(1500.0).fit(train, spilled)
    test = volumes(np.array([160.0, 250.0, 350.0, 450.0]))
    spill, sd = model.predict(test)
    assert np.abs(spill - _spill_truth([v["start_ml"] for v in test])).max() < 1.0, spill
    assert (sd > 0).all()
    glass = model.glass(test)
    assert [g["glass_ml"] for g in glass] == pytest.approx([v["lost_ml"] - s for v, s in zip(test, spill)])
    again = SpillModel.from_dict(model.to_dict())
    assert np.array_equal(again.predict(test)[0], spill) and np.array_equal(again.predict(test)[1], sd)
    with pytest.raises(DataError, match="at least 3"):
        SpillModel(1500.0).fit(train[:2], spilled[:2])
    with pytest.raises(Exception, match="density"):
        SpillModel(0.0)


def test_cross_validated_glass_beats_the_weight_alone_on_a_known_spill(rng):
    """cross_validate_glass: k-fold and leave-one-fill-out, the glass estimate within 10 ml of
    a glass that missed up to 10 ml of what left, where the weight alone is not."""
    from forcelfd.success import cross_validate_glass, within_tolerance

    starts = np.repeat([120.0, 200.0, 300.0, 400.0, 500.0], 10) + rng.normal(0, 2, 50)
    lost = 100.0 + rng.normal(0, 3, 50)
    vols = [{"start_ml": s, "end_ml": s - l, "lost_ml": l} for s, l in zip(starts, lost)]
    spilled = _spill_truth(starts)  # the 200 ml fills spill about 11 ml
    glass = lost - spilled
    alone = within_tolerance(lost - glass, 10.0)
    assert alone["within"] < 50
    kf = cross_validate_glass(vols, spilled, glass, 1500.0, folds=5, seed=0)
    assert kf["within"] == 50 and kf["max_abs_error_ml"] < 1.0 and kf["split"] == "5-fold"
    groups = np.repeat([120, 200, 300, 400, 500], 10)
    lo = cross_validate_glass(vols, spilled, glass, 1500.0, groups=groups)
    assert lo["split"] == "leave-one-group-out" and lo["n"] == 50 and lo["max_abs_error_ml"] > kf["max_abs_error_ml"]
    with pytest.raises(Exception, match="2 groups"):
        cross_validate_glass(vols, spilled, glass, 1500.0, groups=np.zeros(50))


def _write_pours(path, rng, fills, R_world_sensor, density=1500.0):
    """Pours through the real writer whose wrench (sensor axes at q = 0) carries the contents'
    weight along world up: at rest from ``fill``, then 100 ml less; each spilled what the
    known law says, the glass got the rest (labels as replay records them)."""
    from forcelfd.session import SessionReader, SessionWriter, new_record

    w = SessionWriter(path, {"task": {"name": "synthetic"}}, block=True)
    t_ns = 0
    for i, fill in enumerate(fills):
        T = 1500
        lost = 100.0 + rng.normal(0, 2)
        ml = np.where(np.arange(T) < 500, fill, np.where(np.arange(T) > 1000, fill - lost,
                                                         fill - lost * (np.arange(T) - 500) / 500))
        up = -ml * 1e-6 * density * 9.81 + rng.normal(0, 0.005, T)
        recs = new_record(T)
        recs["demo"] = i
        recs["t_ns"] = t_ns + np.arange(T) * 1_000_000
        recs["wrench_ext"] = np.concatenate([np.outer(up, R_world_sensor.T @ [0, 0, 1.0]), np.zeros((T, 3))], axis=1)
        spill = float(_spill_truth(fill))
        w.event("demo_start", t_ns=int(recs["t_ns"][0]), demo=i)
        for r in recs:
            w.put(r)
        w.event("demo_end", t_ns=int(recs["t_ns"][-1]), demo=i, success=i % 2 == 0, returned=True,
                fill_ml=float(fill), spilled_ml=spill, poured_ml=lost - spill)
        t_ns = int(recs["t_ns"][-1]) + 1_000_000
    w.close()
    return SessionReader(path)


def test_the_command_learns_the_spill_and_applies_the_glass_estimate(tmp_path, capsys, monkeypatch):
    """success-model train --density-kg-m3 --spill-label keeps a spill model in the file;
    apply gives each held-out pour's glass estimate (source "model") within 10 ml of its glass
    where the weight alone misses the 200 ml fills; evaluate cross-validates it; a spill label
    without a density is refused in one line."""
    import json

    from forcelfd.robot import sensor_rotations
    from forcelfd.success import _arm, score_trials

    R = sensor_rotations(_arm(), np.zeros((1, 6)))[0]
    fills = np.repeat([120.0, 200.0, 300.0, 400.0, 500.0], 4)
    _write_pours(tmp_path / "a.mcap", rng := np.random.default_rng(3), fills, R)
    _write_pours(tmp_path / "b.mcap", rng, fills[::2], R)
    monkeypatch.chdir(tmp_path)

    def cli(*args):
        return _success_model(capsys, *args)

    code, out, err = cli("train", "a.mcap", "--density-kg-m3", "1500", "--spill-label", "spilled_ml",
                         "--out", "m.json", "--json")
    assert code == 0, err
    assert json.loads(out)["spill"]["n"] == 20 and "spill" in json.loads((tmp_path / "m.json").read_text())
    code, out, err = cli("apply", "m.json", "b.mcap", "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert all(t["volume"]["source"] == "model" for t in doc["trials"])
    assert doc["volume"]["estimate"] == "glass_ml" and doc["volume"]["within"] == doc["volume"]["n"] == 10
    # with the model's own density the trials are weighed once: the weight alone and, beside
    # it, the same glass estimates; another density is refused before anything is read
    code, out, err = cli("apply", "m.json", "b.mcap", "--density-kg-m3", "1500", "--json")
    assert code == 0, err
    both = json.loads(out)
    assert [t["volume"] for t in both["trials"]] == [t["volume"] for t in doc["trials"]]
    assert both["volume"]["within"] < 10 and both["volume"]["applied"]["within"] == 10
    code, _, err = cli("apply", "m.json", "b.mcap", "--density-kg-m3", "1400")
    assert code != 0 and "1500" in err and len(err.strip().splitlines()) == 1
    results = [{"success": True} for _ in range(10)]  # as replay and teach score their trials
    score_trials(SuccessModel.load(tmp_path / "m.json"), results, lambda i, r: (str(tmp_path / "b.mcap"), i))
    assert [r["model_score"]["volume"]["glass_ml"] for r in results] == [t["volume"]["glass_ml"] for t in doc["trials"]]
    code, out, err = cli("evaluate", "b.mcap", "--density-kg-m3", "1500", "--json")
    assert code == 0, err
    assert json.loads(out)["volume"]["within"] < 10  # the weight alone: what left, not the glass
    code, out, err = cli("evaluate", "a.mcap", "--density-kg-m3", "1500", "--spill-label", "spilled_ml",
                         "--groups", "fill_ml", "--json")
    assert code == 0, err
    glass = json.loads(out)["volume"]["glass"]
    assert glass["kfold"]["within"] == 20 and glass["leave_one_group_out"]["n"] == 20
    code, _, err = cli("evaluate", "a.mcap", "--spill-label", "spilled_ml")
    assert code != 0 and "--density-kg-m3" in err and len(err.strip().splitlines()) == 1


def test_a_label_no_trial_has_is_named_with_the_labels_they_have(tmp_path, capsys):
    """--label KEY that no trial carries: one line naming it and the trials' labels (it was
    "cross-validation needs at least 2 successes and 2 failures; got 0 and 0")."""
    _write_session(tmp_path / "a.mcap", np.random.default_rng(4), 8, 0.5)
    code, _, err = _success_model(capsys, "evaluate", str(tmp_path / "a.mcap"), "--label", "outcome")
    lines = err.strip().splitlines()
    assert code != 0 and len(lines) == 1 and "no trial has a 'outcome' label; theirs: " in lines[0]
    assert "success" in lines[0].split("theirs: ")[1]


@pytest.mark.parametrize("args, message", [(["--samples", "0"], "--samples must be from 2 to 10000"),
                                           (["--window-s", "-1"], "--window-s must be a number of seconds > 0"),
                                           (["--window-s", "nan"], "--window-s must be a number of seconds > 0")])
def test_feature_options_are_named_as_given(tmp_path, capsys, args, message):
    """They were refused as the Features fields (n_samples, "the success model's window")."""
    _write_session(tmp_path / "a.mcap", np.random.default_rng(4), 8, 0.5)
    code, _, err = _success_model(capsys, "evaluate", str(tmp_path / "a.mcap"), *args)
    assert code == 2 and len(err.strip().splitlines()) == 1 and message in err


def test_a_label_table_adds_what_was_measured_after_the_trials(tmp_path, capsys, monkeypatch):
    """--labels CSV: trials recorded without labels (as on hardware) get them from a table by
    session name and demo; the model trains on them exactly as on recorded labels, the table
    overrides a recorded label, the session files are not touched, and a table that names a
    trial the sessions do not hold, a bad header or a success label that is not true/false is
    refused in one line."""
    import hashlib
    import json

    from forcelfd.success import read_label_table

    rng = np.random.default_rng(4)
    reader = _write_session(tmp_path / "a.mcap", rng, 16, 0.5)
    before = hashlib.sha256((tmp_path / "a.mcap").read_bytes()).hexdigest()
    truth = {d.index: d.labels["success"] for d in reader.demos}
    rows = ["session,demo,outcome,glass_g"] + [f"a.mcap,{i},{'yes' if ok else 'no'},{100 + i}" for i, ok in truth.items()]
    (tmp_path / "labels.csv").write_text("\n".join(rows) + "\n")
    table = read_label_table(tmp_path / "labels.csv")
    assert table[("a.mcap", 3)] == {"outcome": truth[3], "glass_g": 103}
    by_table = read_segments([tmp_path / "a.mcap"], rule=LabelRule("outcome"), labels=table)
    recorded = read_segments([tmp_path / "a.mcap"])
    assert by_table.y == recorded.y and by_table.trials[5]["labels"]["glass_g"] == 105
    flipped = {k: {"success": not truth[k[1]]} for k in table}
    assert read_segments([tmp_path / "a.mcap"], labels=flipped).y == [not v for v in recorded.y]
    monkeypatch.chdir(tmp_path)

    def cli(*args):
        return _success_model(capsys, *args)

    code, out, err = cli("evaluate", "a.mcap", "--labels", "labels.csv", "--label", "outcome", "--json")
    assert code == 0, err
    assert json.loads(out)["evaluation"] == json.loads(cli("evaluate", "a.mcap", "--json")[1])["evaluation"]
    assert hashlib.sha256((tmp_path / "a.mcap").read_bytes()).hexdigest() == before
    for text, words in (("session,demo,outcome\nb.mcap,0,yes\n", "not among"),
                        ("session,demo,outcome\na.mcap,99,yes\n", "does not hold"),
                        ("demo,session,outcome\na.mcap,0,yes\n", "header"),
                        ("session,demo,outcome\na.mcap,0,maybe\n", "true or false"),
                        ("session,demo,outcome\na.mcap,x,yes\n", "not an index")):
        (tmp_path / "bad.csv").write_text(text)
        code, _, err = cli("evaluate", "a.mcap", "--labels", "bad.csv", "--label", "outcome")
        assert code != 0 and words in err and len(err.strip().splitlines()) == 1, (text, err)
