"""Evaluation: seeds independent of workers, the statistics and targets against scipy/numpy,
the eventual and strict scores, trajectory errors, the offline reproduction, the tables.
Budget: about 25 s (eleven short trials in the loop, one a pouring drink)."""

import importlib.util
import zlib

import numpy as np
import pytest
from scipy.stats import fisher_exact

from forcelfd.dataset import DatasetConfig, DemoData, make_dataset
from forcelfd.errors import ConfigError
from forcelfd.app.experiments import (EvalConfig, aliased_positions, controllers, held_out_split, reproduce_offline,
                                      rmse_deg, score, split, targets, trial_specs)
from forcelfd.app.replay import ControllerSpec, ReplayConfig, TrialSpec, run_trial
from forcelfd.parallel import run_parallel, trial_seed
from forcelfd.policy import Policy
from forcelfd.stats import rate, success_interval, summarize, trajectory_rmse, within
from forcelfd.tables import positions_table, scores_table
from forcelfd.task import demo_schedule


def test_results_do_not_depend_on_the_number_of_workers():
    cfg = ReplayConfig(max_trial_s=1.5)
    specs = [TrialSpec(ControllerSpec("hand-coded"), 4, trial_seed(0, "w", 0), cfg),
             TrialSpec(ControllerSpec("hand-coded"), "random", trial_seed(0, "w", 1), cfg),
             TrialSpec(ControllerSpec("random"), "random", trial_seed(0, "w", 2), cfg)]
    one = run_parallel(run_trial, specs, n_jobs=1, progress=False)
    two = run_parallel(run_trial, specs, n_jobs=2, progress=False)
    for a, b in zip(one, two):
        a.pop("wall_s"), b.pop("wall_s")
        assert a == b
    assert one[1]["start_xy"] != one[2]["start_xy"]  # different seeds, different random starts
    assert one[0]["outcome"] in ("success", "timeout") and one[0]["duration_s"] <= 1.5


def test_trial_seeds_come_from_seed_experiment_and_index():
    seeds = {trial_seed(s, e, i) for s in (0, 1) for e in ("a", "b") for i in range(50)}
    assert len(seeds) == 200 and all(0 <= v < 2**31 for v in seeds)
    ref = np.random.SeedSequence(5, spawn_key=(zlib.crc32(b"positions"), 3)).generate_state(1)[0] >> 1
    assert trial_seed(5, "positions", 3) == ref
    # every controller replays the same start from the same seed (common random numbers)
    cfg = EvalConfig(sessions="none")
    a = trial_specs(ControllerSpec("hand-coded"), [3, "random"], 2, cfg, None, "x")
    b = trial_specs(ControllerSpec("random"), [3, "random"], 2, cfg, None, "x")
    assert [s.seed for s in a] == [s.seed for s in b] and len({s.seed for s in a}) == 4


def test_summary_statistics_match_numpy():
    rng = np.random.default_rng(0)
    times = rng.uniform(1, 5, 12)
    rows = [{"controller": "c", "start": "1", "success": bool(i % 3), "time_s": float(t) if i % 3 else None,
             "outcome": "success" if i % 3 else ("held" if i == 3 else "timeout")} for i, t in enumerate(times)]
    (s,) = summarize(rows)
    ok = times[[i for i in range(12) if i % 3]]
    assert s["n"] == 12 and s["success"] == pytest.approx(8 / 12) and s["held"] == 1
    assert s["mean_s"] == pytest.approx(ok.mean()) and s["std_s"] == pytest.approx(ok.std(ddof=1))
    assert s["median_s"] == pytest.approx(np.median(ok))


def _trials(controller, exp, start, successes, n, time_s=2.0):
    """``n`` trials, the first ``successes`` of them successful after ``time_s`` (a number, or
    one per success)."""
    times = np.broadcast_to(np.asarray(time_s, dtype=float), (successes,))
    return [{"controller": controller, "experiment": exp, "start": start, "index": i, "success": i < successes,
             "time_s": float(times[i]) if i < successes else None, "outcome": "success" if i < successes else "timeout"}
            for i in range(n)]


def _target(items, *words):
    (t,) = [t for t in items if all(w in t["target"] for w in words)]
    return t


def test_targets_measure_rate_margin_and_time_ratio():
    aliasing = {"1": 0.1, "2": 0.5, "3": 0.4, "4": 0.05}
    late = np.r_[np.full(188, 3.0), np.full(6, 30.0)]  # 194 of 200 eventually, 188 within 20 s
    trials = (_trials("GMRa", "random", "random", 194, 200, late) + _trials("teacher", "random", "random", 200, 200, 2.5)
              + _trials("GMRa", "positions", "2", 8, 8, 3.0) + _trials("GMR", "positions", "2", 2, 8)
              + _trials("GMRa", "positions", "3", 7, 8, [3.0] * 5 + [25.0] * 2) + _trials("GMR", "positions", "3", 4, 8)
              + _trials("GMR", "positions", "1", 0, 8) + _trials("teacher", "positions", "2", 8, 8, 1.0))
    res = {"aliasing": aliasing, "trials": trials}
    items = targets(res, strict_s=20.0)
    assert aliased_positions(aliasing) == ["2", "3"]
    ev, strict = _target(items, "random starts, eventually"), _target(items, "random starts, within 20 s")
    assert ev["measured"] == 0.97 and ev["n"] == 200 and ev["met"] and "200" in ev["goal"]
    assert ev["ci95"] == [round(v, 3) for v in success_interval(194, 200)]
    assert strict["measured"] == 0.94 and not strict["met"]
    assert strict["ci95"] == [round(v, 3) for v in success_interval(188, 200)]
    # 75 trials of 100 are not "over >= 200"
    assert not _target(targets({"aliasing": aliasing, "trials": trials[100:]}), "random starts, eventually")["met"]
    pos_ev, pos_strict = _target(items, "trained positions, eventually"), _target(items, "trained positions, within")
    assert pos_ev["measured"] == pytest.approx(15 / 16) and "below 0.95: 3" in pos_ev["target"] and not pos_ev["met"]
    assert pos_strict["measured"] == pytest.approx(13 / 16)
    margin = _target(items, "beats GMR", "eventually")
    assert "2, 3" in margin["target"] and margin["measured"] == pytest.approx(15 / 16 - 6 / 16, abs=1e-3)
    assert margin["n"] == 16 and margin["n_other"] == 16 and "GMRa 15/16, GMR 6/16" in margin["target"]
    p = fisher_exact([[15, 1], [6, 10]], alternative="greater").pvalue
    assert margin["p_value"] == pytest.approx(p, rel=1e-12) and margin["met"] == (p < 0.01)
    p = fisher_exact([[13, 3], [6, 10]], alternative="greater").pvalue
    assert _target(items, "beats GMR", "within 20 s")["p_value"] == pytest.approx(p, rel=1e-12)
    ratios = [t for t in items if "median time" in t["target"]]
    assert [r["measured"] for r in ratios] == [3.0, 1.2] and [r["met"] for r in ratios] == [False, True]
    assert [r["n"] for r in ratios] == [8, 194]  # the starts both took the ball out from (eventually)
    assert len(targets(res)) == len(items) - 3  # without a strict limit: the eventual scores alone
    # GMRa only from position 3 (3 s), the teacher from 2 (1 s) and 3 (6 s): paired 3 / 6, not 3 / 3.5
    paired = (_trials("GMRa", "positions", "3", 7, 8, 3.0) + _trials("teacher", "positions", "2", 8, 8, 1.0)
              + _trials("teacher", "positions", "3", 8, 8, 6.0))
    ratio = next(t for t in targets({"aliasing": aliasing, "trials": paired}) if "same positions" in t["target"])
    assert ratio["n"] == 7 and ratio["measured"] == pytest.approx(0.5)


def test_strict_score_counts_the_trials_within_the_limit():
    """The strict score is the eventual trials' successes with time_s <= max_trial_s (the limit
    itself included), counted from the same trials; its interval and times are those of that
    subset."""
    rng = np.random.default_rng(4)
    n = 300
    ok = rng.random(n) < 0.8
    t = np.round(rng.uniform(0.5, 60.0, n), 1)
    t[:5] = 20.0  # on the limit: within it
    rows = [{"controller": "c", "start": str(i % 3), "success": bool(o), "time_s": float(v) if o else None,
             "outcome": "success" if o else "timeout"} for i, (o, v) in enumerate(zip(ok, t))]
    for r in summarize(rows, strict_s=20.0):
        sel = np.array([int(x["start"]) == int(r["start"]) for x in rows])
        strict_t = t[sel & ok & (t <= 20.0)]
        assert r["strict_k"] == len(strict_t) == sum(within(x, 20.0) for x in rows if x["start"] == r["start"])
        assert r["k"] == int((sel & ok).sum()) and r["strict_k"] < r["k"]
        assert r["strict_success"] == pytest.approx(len(strict_t) / sel.sum())
        assert r["strict_ci95"] == [round(v, 3) for v in success_interval(len(strict_t), int(sel.sum()))]
        assert r["strict_mean_s"] == pytest.approx(strict_t.mean())
        assert r["strict_median_s"] == pytest.approx(np.median(strict_t))
        assert r["mean_s"] == pytest.approx(t[sel & ok].mean())  # the eventual times: every success
    assert rate(rows, 20.0) == pytest.approx(np.sum(ok & (t <= 20.0)) / n) and rate(rows) == pytest.approx(ok.mean())
    assert "strict_k" not in summarize(rows)[0]  # no strict limit, no strict score


def test_trajectory_rmse_is_zero_for_identical_and_the_offset_for_an_offset():
    rng = np.random.default_rng(5)
    q = np.cumsum(rng.normal(0, 0.01, (400, 2)), axis=0)
    assert np.array_equal(trajectory_rmse(q, q), np.zeros(2))
    assert trajectory_rmse(q[:, 0], q[:, 0] + 0.07) == pytest.approx(0.07, abs=1e-12)
    assert np.allclose(trajectory_rmse(q, q - [0.02, -0.3]), [0.02, 0.3], atol=1e-12)
    # over the common duration: a longer trajectory's tail is not compared
    assert trajectory_rmse(q[:300, 0], np.r_[q[:300, 0] + 0.01, np.full(50, 9.0)]) == pytest.approx(0.01, abs=1e-12)
    with pytest.raises(ConfigError):
        trajectory_rmse([], q[:, 0])
    # drinks: the tilt is taken from each drink's own start; a policy 0.05 rad above the
    # teacher from the second sample on differs by 0.05 * sqrt((T - 1) / T)
    from forcelfd.app.experiments import compare_to_teacher

    base = np.r_[0.0, np.linspace(0.0, 2.0, 99)]
    teacher = {"condition": "interpolated", "start": "450", "index": 0, "q6_rad": (base + 0.001).tolist(),
               "q6_dt_s": 0.02, "poured_ml": 101.0, "duration_s": 6.0}
    policy = dict(teacher, q6_rad=np.r_[0.0, base[1:] + 0.05].tolist(), poured_ml=90.0)
    compare_to_teacher([policy], [teacher])
    assert policy["tilt_rmse_rad"] == pytest.approx(0.05 * np.sqrt(99 / 100), abs=1e-4)
    assert policy["max_tilt_rad"] == pytest.approx(2.05) and policy["teacher_max_tilt_rad"] == pytest.approx(2.0)
    assert policy["teacher_poured_ml"] == 101.0


def test_a_small_evaluation_scores_eventually_and_within_the_strict_limit(tmp_path):
    """Real trials (the teacher and the hand-coded rules from positions 4 and 9, the loop and
    world as in ``forcelfd evaluate``) run to the eventual limit and are scored twice: the
    teacher takes the ball out from position 4 in about 1.5 s (the demonstrations take 1.5 to
    5 s), past the strict 1.2 s here, so a trial cut at the strict limit would have lost it."""
    from forcelfd.app.replay import identify_payload_file

    cfg = EvalConfig(max_trial_s=1.2, eventual_s=4.0, sessions="none",
                     payload=str(identify_payload_file(tmp_path / "payload.json", "ball-in-box", 0)))
    ctrl = controllers("p.json")
    specs = [s for name in ("teacher", "hand-coded") for s in trial_specs(ctrl[name], [4, 9], 1, cfg, None, "positions")]
    assert {s.config.max_trial_s for s in specs} == {4.0}  # each trial runs to the eventual limit
    trials = run_parallel(run_trial, specs, n_jobs=2, progress=False)
    assert all(r["duration_s"] <= 4.0 for r in trials)
    assert any(r["success"] and r["time_s"] > 1.2 for r in trials)
    summary = score(trials, cfg.max_trial_s)
    rows = summary["sets"]
    assert {r["controller"] for r in rows} == {"teacher", "hand-coded"} and all(r["n"] == 2 for r in rows)
    for r in rows:
        mine = [x for x in trials if x["controller"] == r["controller"]]
        assert r["k"] == sum(x["success"] for x in mine)
        assert r["strict_k"] == sum(x["success"] and x["time_s"] <= 1.2 for x in mine) <= r["k"]
    table = scores_table(rows, ["teacher", "hand-coded"])
    assert "success within 1.2 s" in table and "trained positions" in table
    per_start = positions_table(summary["positions"], ["teacher", "hand-coded"])
    assert len(per_start.splitlines()) == 4  # header, rule, positions 4 and 9


def test_success_interval_is_clopper_pearson():
    """Against the interval's definition through the beta distribution (an independent formula:
    the quantiles of Beta(k, n - k + 1) and Beta(k + 1, n - k)), and its coverage by
    simulation: at least 95 % of 20,000 simulated runs of 100 trials at p = 0.93 contain p."""
    from scipy.stats import beta

    from forcelfd.errors import ConfigError
    from forcelfd.tables import targets_table

    for k, n in [(93, 100), (7, 10), (14, 16), (100, 100), (0, 12), (1, 10)]:
        lo, hi = success_interval(k, n)
        ref_lo = 0.0 if k == 0 else beta.ppf(0.025, k, n - k + 1)
        ref_hi = 1.0 if k == n else beta.ppf(0.975, k + 1, n - k)
        assert lo == pytest.approx(ref_lo, abs=1e-9) and hi == pytest.approx(ref_hi, abs=1e-9)
    lo, hi = success_interval(93, 100)
    assert 0.86 < lo < 0.87 and 0.97 < hi < 0.975  # 95 % is not ruled out by 93 of 100
    rng = np.random.default_rng(0)
    ks = rng.binomial(100, 0.93, size=20_000)
    table = {k: success_interval(int(k), 100) for k in np.unique(ks)}
    assert np.mean([table[k][0] <= 0.93 <= table[k][1] for k in ks]) >= 0.95
    assert success_interval(0, 0) is None
    with pytest.raises(ConfigError, match="0..10"):
        success_interval(11, 10)
    md = targets_table([{"target": "x", "measured": 0.93, "ci95": [0.861, 0.971], "n": 100, "goal": ">= 0.95",
                         "met": False},
                        {"target": "y", "measured": 0.5, "n": 16, "n_other": 20, "p_value": 0.00123,
                         "test": "one-sided Fisher exact", "goal": "p < 0.01", "met": True}])
    assert "| x | 0.930 | 86-97 % | 100 |  | >= 0.95 | **no** |" in md
    assert "| y | 0.500 |  | 16 vs 20 | 0.0012 (one-sided Fisher exact) | p < 0.01 | yes |" in md


def _demo(i, position, rng, T=30):
    return DemoData("s.mcap", i, {"initial_position": position}, np.arange(T) * 20_000_000,
                    rng.normal(size=(T, 6)), np.zeros((T, 0)), rng.normal(size=(T, 6)))


def test_held_out_split_keeps_one_demonstration_per_position():
    rng = np.random.default_rng(1)
    demos = [_demo(i, 1 + i // 3, rng) for i in range(9)]
    ds = make_dataset(demos, DatasetConfig(task="ball-in-box"))
    train, test = held_out_split(ds)
    assert [d.index for d in test] == [0, 3, 6] and [d.index for d in train] == [1, 2, 4, 5, 7, 8]
    with pytest.raises(ConfigError):
        held_out_split(make_dataset(demos[::3], DatasetConfig(task="ball-in-box")))


def _linear_policy(A):
    """A one-state GMRa whose regression is exactly y = A x (x: Tx, Ty; y: six velocities)."""
    A = np.asarray(A, float)
    cov = np.block([[np.eye(2), A.T], [A, A @ A.T + 0.01 * np.eye(6)]])
    return Policy("ball-in-box", "gmra", 50.0, ["Tx", "Ty"], [["wrench_base", 3], ["wrench_base", 4]],
                  [f"dq{j + 1}" for j in range(6)], "dq_cmd", np.zeros(2), np.ones(2), np.zeros(6), np.ones(6),
                  np.ones(1), np.ones((1, 1)), np.zeros((1, 8)), cov[None], np.ones(1))


def test_offline_reproduction_integrates_the_predicted_velocities():
    rng = np.random.default_rng(2)
    A = rng.normal(size=(6, 2))
    demo = _demo(0, 1, rng)
    policy = _linear_policy(A)
    q_hat, q_true = reproduce_offline(policy, demo)
    assert np.allclose(q_hat, np.cumsum(demo.wrench[:, [3, 4]] @ A.T, axis=0) * 0.02, atol=1e-12)
    assert np.allclose(q_true, np.cumsum(demo.outputs, axis=0) * 0.02)
    exact = _demo(1, 1, rng)
    exact.outputs = exact.wrench[:, [3, 4]] @ A.T
    assert np.allclose(rmse_deg(policy, [exact]), 0.0, atol=1e-9)
    err = np.degrees(np.sqrt(np.mean((q_hat - q_true) ** 2, axis=0)))
    assert np.allclose(rmse_deg(policy, [demo]), err)


def test_schedule_and_split():
    assert demo_schedule(40) == [p for p in range(1, 11) for _ in range(4)]
    assert demo_schedule(5, [4, 9]) == [4, 4, 4, 9, 9]
    assert [len(c) for c in split(list(range(7)), 2)] == [4, 3] and split([1], 4) == [[1]]
    with pytest.raises(ConfigError):
        demo_schedule(0)


def test_positions_table_cells():
    rows = summarize(_trials("GMRa", "positions", "1", 3, 4, 2.0) + _trials("teacher", "positions", "1", 4, 4, 1.5))
    table = positions_table(rows, ["teacher", "GMRa", "GMR"])
    assert "| 1 | 100 %, 1.50 ± 0.00 s | 75 %, 2.00 ± 0.00 s | - |" in table
    t = [2.0, 30.0, 40.0]  # one success within 20 s, three eventually
    rows = summarize(_trials("GMRa", "positions", "1", 3, 4, t), strict_s=20.0)
    cell = f"75 % / 25 %, {np.mean(t):.2f} ± {np.std(t, ddof=1):.2f} s"
    assert f"| 1 | {cell} |" in positions_table(rows, ["GMRa"])
    sets = summarize(_trials("GMRa", "positions", "1", 3, 4, t), ("controller", "experiment"), 20.0)

    def ci(k, n):
        lo, hi = success_interval(k, n)
        return f"{100 * lo:.0f}-{100 * hi:.0f} %"

    assert (f"| GMRa | trained positions | 4 | 3/4 = 75 % ({ci(3, 4)}) | 1/4 = 25 % ({ci(1, 4)}) | 30.00 | "
            f"{np.mean(t):.2f} ± {np.std(t, ddof=1):.2f} s |") in scores_table(sets, ["GMRa"])
    assert list(controllers("p.json")) == ["teacher", "GMRa", "GMR", "hand-coded", "random"]


def test_evaluation_settings_are_checked():
    with pytest.raises(ConfigError, match="unknown experiment"):
        EvalConfig(experiments=("fig99",))
    if importlib.util.find_spec("ray") is None:
        with pytest.raises(ConfigError, match="needs Ray"):
            run_parallel(run_trial, [TrialSpec(ControllerSpec("hand-coded"), 4, 0)], n_jobs=2, backend="ray",
                         progress=False)
    with pytest.raises(ConfigError, match="jobs"):
        run_parallel(run_trial, [], n_jobs=0)
    with pytest.raises(ConfigError, match="joint_inputs must be distinct joint numbers"):
        EvalConfig(joint_inputs=(0,))
    with pytest.raises(ConfigError, match="eventual limit"):
        EvalConfig(max_trial_s=20.0, eventual_s=10.0)
    with pytest.raises(ConfigError, match="state_trials_per_position"):
        EvalConfig(state_trials_per_position=-1)


def test_model_size_trials_per_position():
    """The model-size experiment replays each size ``state_trials_per_position`` times from each
    of the ten positions (default once, as before), then from its random starts; within a size
    every trial has its own seed, and the sizes share them (paired)."""
    from forcelfd.app.experiments import states_specs

    for per in (1, 2):
        specs = states_specs({2: "a.json", 3: "b.json"}, EvalConfig(state_trials_per_position=per,
                                                                      state_random_trials=3), None)
        seeds = []
        for name in ("2 states", "3 states"):
            mine = [s for s in specs if s.controller.name == name]
            assert sorted(s.start for s in mine if s.start != "random") == sorted(list(range(1, 11)) * per)
            assert sum(s.start == "random" for s in mine) == 3
            seeds.append([s.seed for s in mine])
            assert len(set(seeds[-1])) == len(mine)
        assert seeds[0] == seeds[1]


def test_evaluate_scores_as_the_paper_by_default():
    """``forcelfd evaluate`` with no scoring options: a ball-in-box trial runs to 300 s with no
    stall rule (the paper's robot kept trying; docs/notes/2026-12-24-eventually-at-300-s.md),
    the strict 20 s score taken from the same trials, drinks keep the replay's stall rule;
    ``--quick`` runs 60 s trials unless ``--eventual-s`` says otherwise; the earlier scoring is
    two options away, and a bad window is refused in one line."""
    import argparse

    from forcelfd.app.experiments import trial_rule
    from forcelfd.commands import evaluate as cmd

    p = argparse.ArgumentParser()
    p.add_argument("--seed", type=int, default=0)
    cmd.add_arguments(p)
    cfg = cmd.config_from_args(p.parse_args([]))
    assert (cfg.eventual_s, cfg.stall_s, cfg.max_trial_s) == (300.0, 0.0, 20.0)
    assert cfg.pouring_stall_s == ReplayConfig().stall_s == 5.0
    assert cmd.config_from_args(p.parse_args(["--quick"])).eventual_s == 60.0
    assert cmd.config_from_args(p.parse_args(["--quick", "--eventual-s", "90"])).eventual_s == 90.0
    old = cmd.config_from_args(p.parse_args(["--eventual-s", "60", "--stall-s", "5"]))
    assert (old.eventual_s, old.stall_s, old.pouring_stall_s) == (60.0, 5.0, 5.0)
    assert "with no stall rule" in trial_rule({"eventual_s": cfg.eventual_s, "stall_s": cfg.stall_s})
    with pytest.raises(ConfigError, match="--pouring-stall-s"):
        cmd.config_from_args(p.parse_args(["--pouring-stall-s", "-2"]))


def _synthetic_session(path, end_labels=None):
    """Four synthetic ball-in-box demonstrations (``forcelfd.bench.learn``) in a session file;
    ``end_labels(i, duration_s)``: extra labels of demonstration i's ``demo_end`` (default: its
    ``duration_s``, the whole demonstration, as ``forcelfd teleop`` labels a success)."""
    from forcelfd.bench.learn import synthetic_ball_in_box
    from forcelfd.session import SessionWriter, new_record

    end_labels = end_labels or (lambda i, d: {"duration_s": round(d, 3)})
    w = SessionWriter(path, block=True)
    t0 = 0
    for i, (t_ns, sig, labels) in enumerate(synthetic_ball_in_box(seed=3, n_demos=4, speed=1.0)):
        recs = new_record(len(t_ns))
        recs["t_ns"], recs["demo"] = t_ns + t0, i
        for name in ("wrench_ext", "dq_cmd", "q", "q_cmd"):
            recs[name] = sig[name]
        w.event("demo_start", t_ns=int(recs["t_ns"][0]), demo=i, **labels)
        for r in recs:
            w.put(r)
        extra = end_labels(i, (int(recs["t_ns"][-1]) - int(recs["t_ns"][0])) * 1e-9)
        w.event("demo_end", t_ns=int(recs["t_ns"][-1]), demo=i, success=True, **extra)
        t0 = int(recs["t_ns"][-1]) + 1_000_000_000
    w.close()
    return path


def test_evaluate_end_at_success_reaches_the_training_set(tmp_path):
    """``forcelfd evaluate``: by default (the task's) ``learn`` ends each ball-in-box
    demonstration at its labelled success (half its length here), so the training set has about
    half the samples; ``--no-end-at-success`` keeps them all; a success with no duration is
    refused."""
    import argparse
    from dataclasses import replace

    from forcelfd.app.experiments import learn
    from forcelfd.commands import evaluate as cmd
    from forcelfd.errors import DataError
    from forcelfd.hmm import HMMConfig
    from forcelfd.learn import TrainSettings
    from forcelfd.mifs import MIFSConfig

    p = argparse.ArgumentParser()
    p.add_argument("--seed", type=int, default=0)
    cmd.add_arguments(p)
    assert cmd.config_from_args(p.parse_args([])).end_at_success is True  # the task's: on for ball-in-box
    assert cmd.config_from_args(p.parse_args(["--end-at-success"])).end_at_success is True
    keep = cmd.config_from_args(p.parse_args(["--no-end-at-success"]))
    assert keep.end_at_success is False
    settings = TrainSettings(mifs=MIFSConfig(k=2), hmm=HMMConfig(n_restarts=1, n_jobs=1), states=(2,))
    cfg = replace(cmd.config_from_args(p.parse_args([])), train=settings)
    keep = replace(keep, train=settings)
    say = lambda m: None  # noqa: E731
    half = _synthetic_session(tmp_path / "half.mcap", lambda i, d: {"duration_s": round(d / 2, 3)})
    (tmp_path / "a").mkdir(), (tmp_path / "b").mkdir()
    full, _ = learn([half], "ball-in-box", tmp_path / "a", keep, "p.json", "r", say=say)
    cut, _ = learn([half], "ball-in-box", tmp_path / "b", cfg, "p.json", "r", say=say)
    assert abs(cut.n_samples / full.n_samples - 0.5) < 0.02
    with pytest.raises(DataError, match="duration_s"):
        learn([_synthetic_session(tmp_path / "none.mcap", lambda i, d: {})], "ball-in-box", tmp_path, cfg, "p.json",
              "r", say=say)


def test_evaluate_joint_inputs_reach_the_trained_policy(tmp_path):
    """``forcelfd evaluate --joint-inputs 5,6 --joint-scale 0.01``: the run's config carries them and
    ``learn`` trains a ball-in-box policy that reads q5 and q6 (sessions from the synthetic teacher)."""
    import argparse

    from forcelfd.commands import evaluate as cmd
    from forcelfd.app.experiments import learn

    p = argparse.ArgumentParser()
    p.add_argument("--seed", type=int, default=0)
    cmd.add_arguments(p)
    cfg = cmd.config_from_args(p.parse_args(["--joint-inputs", "5,6", "--joint-scale", "0.01", "--k", "2"]))
    assert cfg.joint_inputs == (5, 6) and cfg.train.joint_scale_rad == 0.01
    assert cmd.config_from_args(p.parse_args([])).joint_inputs == ()  # the paper's: the wrench alone
    _synthetic_session(tmp_path / "s.mcap")
    from dataclasses import replace

    from forcelfd.learn import TrainSettings
    from forcelfd.hmm import HMMConfig
    from forcelfd.mifs import MIFSConfig

    cfg = replace(cfg, train=TrainSettings(mifs=MIFSConfig(k=2), hmm=HMMConfig(n_restarts=1, n_jobs=1), states=(2,),
                                           joint_scale_rad=0.01))
    dataset, result = learn([tmp_path / "s.mcap"], "ball-in-box", tmp_path, cfg, "policy.json", "training", say=lambda m: None)
    assert dataset.state_names == ["q5", "q6"]
    policy = Policy.load(tmp_path / "policy.json")
    assert policy.input_names[-2:] == ["q5", "q6"] and policy.input_sources[-2:] == [["q", 4], ["q", 5]]
    # offline, the policy reads exactly the training inputs (wrench and the recorded q5, q6)
    from forcelfd.app.experiments import _q_rows, aliasing_index

    d = dataset.demos[0]
    X = np.array([policy.inputs_from(**{d.wrench_signal: w}, q=q) for w, q in zip(d.wrench, _q_rows(policy, d))])
    np.testing.assert_array_equal(X, dataset.demo_inputs(d, result.mifs.selected))
    pred, shown = reproduce_offline(policy, d)
    assert pred.shape == shown.shape == (len(d), 6) and np.all(np.isfinite(pred))
    assert set(aliasing_index(tmp_path / "policy.json", dataset)) == {str(x.labels["initial_position"]) for x in dataset.demos}


def test_pouring_fill_levels_summary_and_targets():
    from forcelfd.app.experiments import pouring_starts, pouring_summary, pouring_targets

    starts = pouring_starts({0: 500.0, 1: 400.0, 2: 300.0, 3: 200.0})
    assert starts == {"trained": [500.0, 400.0, 300.0, 200.0], "interpolated": [450.0, 350.0, 250.0],
                      "extrapolated": [150.0, 100.0]}
    poured = [100.0, 112.0, 115.0, 80.0, 0.0]
    back = [True, False, True, True, False]  # the 112 ml drink timed out short of upright
    trials = [{"condition": c, "start": "450", "fill_ml": 451.0, "poured_ml": v, "returned": b,
               "success": b and abs(v - 100) <= 15,
               "outcome": ("success" if abs(v - 100) <= 15 else "missed") if b else ("timeout" if v else "held")}
              for c, v, b in zip(["interpolated"] * 4 + ["extrapolated"], poured, back)]
    rows = {r["condition"]: r for r in pouring_summary(trials)}
    assert rows["interpolated"]["mean_ml"] == pytest.approx(np.mean(poured[:4]))
    assert rows["interpolated"]["std_ml"] == pytest.approx(np.std(poured[:4], ddof=1))
    # the volume alone (115 ml is on the boundary: in), back upright, and both
    assert rows["interpolated"]["within"] == pytest.approx(3 / 4)
    assert rows["interpolated"]["returned"] == pytest.approx(3 / 4)
    assert rows["interpolated"]["success"] == pytest.approx(2 / 4)
    assert rows["interpolated"]["outcomes"] == {"missed": 1, "success": 2, "timeout": 1}
    interp, volume, both, extra = pouring_targets(trials)
    assert "interpolated fill levels" in interp["target"] and ">= 64 drinks" in interp["goal"]
    assert interp["measured"] == pytest.approx(3 / 4) and interp["n"] == 4 and interp["met"] is False
    assert volume["measured"] == pytest.approx(3 / 4) and volume["met"] is False and volume["n"] == 4
    assert volume["ci95"] == [round(v, 3) for v in success_interval(3, 4)] and extra["ci95"] == [0.0, 0.975]
    assert both["measured"] == pytest.approx(2 / 4) and both["met"] is False and "back at the start pose" in both["target"]
    assert extra["met"] is None and extra["measured"] == 0.0
    good = [dict(t, condition="interpolated", poured_ml=100.0, returned=True, success=True, index=i)
            for i, t in enumerate(trials[:4] * 16)]
    interp, volume, *_ = pouring_targets(good)
    assert interp["n"] == 64 and interp["met"] is True and volume["met"] is True
    assert pouring_targets(good[:63])[0]["met"] is False  # 63 drinks are fewer than the 64 of the goal
    trained = [dict(t, condition="trained") for t in good[:4]]
    assert len(pouring_targets(trained)) == 3 and pouring_targets(trained)[0]["met"] is True  # no interpolated row
    # per condition: the volume with its interval, the tilt against the teacher's drinks
    from forcelfd.app.experiments import pouring_conditions

    for k, r in enumerate(trials):
        r |= {"index": k, "tilt_rmse_rad": 0.1 * k, "max_tilt_rad": 2.0}
    teacher = [dict(r, poured_ml=100.0, max_tilt_rad=2.2) for r in trials]
    interp_row, extra_row = pouring_conditions(trials, teacher)
    assert interp_row["condition"] == "interpolated" and interp_row["n"] == 4 and interp_row["k"] == 3
    assert interp_row["ci95"] == [round(v, 3) for v in success_interval(3, 4)]
    assert interp_row["tilt_rmse_rad"] == pytest.approx(0.15) and interp_row["tilt_rmse_sd_rad"] == pytest.approx(
        np.std([0.0, 0.1, 0.2, 0.3], ddof=1))
    assert interp_row["teacher_k"] == interp_row["teacher_n"] == 4 and interp_row["teacher_max_tilt_rad"] == 2.2
    assert extra_row["n"] == 1 and extra_row["tilt_rmse_sd_rad"] is None


def test_servo_sag_is_the_median_lag_of_the_arm_behind_its_targets():
    """Pouring: the servos hold a loaded joint short of its target; the offline reproduction
    feeds the policy's targets back less that static sag (the median of q_cmd(t+1) - q(t+1)),
    which a brief dynamic lag of a moving joint does not shift."""
    from forcelfd.app.experiments import servo_sag

    rng = np.random.default_rng(2)
    T = 200
    sag = np.array([0.0, -3e-4, -6e-4, -5e-4, 0.0, 1.2e-3])
    q = np.cumsum(rng.normal(0, 1e-3, (T + 1, 6)), axis=0)
    q_cmd = q + sag
    q_cmd[80:90, 5] += 0.03  # a fast move: the joint lags its target for ten ticks
    demo = DemoData("s", 0, {}, np.arange(T) * 20_000_000, np.zeros((T, 6)), q[:-1], q_cmd[1:])
    assert np.allclose(servo_sag(demo), sag, atol=1e-12)
    short = DemoData("s", 0, {}, np.zeros(1, dtype=np.int64), np.zeros((1, 6)), q[:1], q_cmd[1:2])
    assert np.array_equal(servo_sag(short), np.zeros(6))


def test_a_teachers_drink_is_its_own_reference(tmp_path):
    """A real drink through :func:`run_pour_trial` (the scripted teacher, the loop and fluid as in
    ``forcelfd evaluate``): its tilt is read back from its session at 50 Hz from the drink's
    start (upright, then past the 0.3 rad at which fluid pours), the session is removed as
    ``keep="failures"`` says of a success, and the same fill and seed pour the same drink again,
    so the teacher's drink is a reference with tilt RMSE 0 to itself."""
    from dataclasses import replace

    from forcelfd.app.experiments import compare_to_teacher, run_pour_trial
    from forcelfd.app.replay import identify_payload_file

    cfg = ReplayConfig(task="pouring", max_trial_s=12.0,
                       payload=str(identify_payload_file(tmp_path / "payload.json", "pouring", 0)))
    spec = TrialSpec(ControllerSpec("teacher", name="teacher"), 400.0, trial_seed(0, "pour-400", 0), cfg,
                     out=str(tmp_path / "drink.mcap"), keep="failures",
                     labels={"experiment": "pouring", "condition": "trained", "start": "400", "index": 0})
    a, b = run_parallel(run_pour_trial, [spec, replace(spec, out=None)], n_jobs=1, progress=False)
    assert a["success"] and a["session"] is None and not (tmp_path / "drink.mcap").exists()
    q = np.asarray(a["q6_rad"])
    assert a["q6_dt_s"] == pytest.approx(0.02) and abs(len(q) - a["duration_s"] / 0.02) <= 1
    assert abs(q[0] - q[-1]) < 0.05 and q.max() - q[0] > 0.3  # upright at both ends, poured between
    assert a["poured_ml"] == b["poured_ml"] and a["q6_rad"] == b["q6_rad"]
    compare_to_teacher([a], [b])
    assert a["tilt_rmse_rad"] == 0.0 and a["max_tilt_rad"] == a["teacher_max_tilt_rad"] == round(q.max() - q[0], 4)


def test_evaluate_refuses_a_folder_that_holds_files(tmp_path, capsys):
    """``forcelfd evaluate --out DIR``: a folder holding a previous run is not written into
    unless --overwrite says so; one line, exit 2, nothing recorded and the file untouched."""
    from forcelfd import cli

    out = tmp_path / "results"
    out.mkdir()
    (out / "results.json").write_text("{\"kept\": true}")
    code = cli.main(["evaluate", "--out", str(out), "--quick"])
    err = capsys.readouterr().err
    assert code == 2 and "holds files" in err and err.count("\n") == 1
    assert (out / "results.json").read_text() == "{\"kept\": true}" and sorted(p.name for p in out.iterdir()) == ["results.json"]


def test_a_multimap_models_own_drinks_share_gmras_bottles_and_are_paired_with_them():
    """``forcelfd evaluate --model hdp|roger`` on pouring: the model's own regression pours the
    same bottles as GMRa (the same fill levels and trial seeds), and its drinks are summarised
    apart and paired with GMRa's drink by drink (exact McNemar on the discordant drinks)."""
    from forcelfd.app.experiments import EvalConfig, own_pouring, pouring_specs
    from forcelfd.learn import TrainSettings

    starts = {"trained": [500.0, 300.0], "interpolated": [400.0]}
    plain = pouring_specs("p.json", starts, 2, EvalConfig(), None)
    assert sorted({s.controller.label for s in plain}) == ["GMRa", "teacher"]
    for regression, label in (("switch", "switch"), ("roger", "ROGER")):
        cfg = EvalConfig(train=TrainSettings(model="hdp" if regression == "switch" else "roger", regression=regression))
        specs = pouring_specs("p.json", starts, 2, cfg, None)
        by = {}
        for s in specs:
            by.setdefault(s.controller.label, []).append((s.start, s.seed, s.labels["condition"]))
        assert sorted(by) == sorted(["GMRa", label, "teacher"]) and by[label] == by["GMRa"] == by["teacher"]
        assert all(s.controller.regression == regression for s in specs if s.controller.label == label)

    def drink(ctrl, i, ok):
        return {"controller": ctrl, "condition": "trained", "start": "500", "index": i, "fill_ml": 500.0,
                "poured_ml": 100.0 if ok else 60.0, "returned": True, "success": ok, "q6_rad": [0.0, 0.5 + i, 0.0],
                "outcome": "success" if ok else "missed", "duration_s": 5.0}
    gm = [True] * 8 + [False, True]
    sw = [False] * 7 + [True, True, False]
    drinks = [drink("GMRa", i, v) for i, v in enumerate(gm)] + [drink("switch", i, v) for i, v in enumerate(sw)]
    teacher = [drink("teacher", i, True) for i in range(10)]
    o = own_pouring("switch", drinks, [d for d in drinks if d["controller"] == "GMRa"], teacher)
    assert o["success"]["k"] == 2 and o["success"]["n"] == 10 and len(o["trials"]) == 10
    assert o["paired"]["only_a"] == 8 and o["paired"]["only_b"] == 1 and o["paired"]["n"] == 10
    assert o["paired"]["p_two_sided"] == pytest.approx(0.0390625)  # binomial: 2 * P(X <= 1 | 9, 1/2)
    assert o["conditions"][0]["k"] == 2 and all("tilt_rmse_rad" in r for r in o["trials"])


def test_a_trial_two_cells_share_runs_once_and_gives_what_running_it_gives(tmp_path, teach_policy):
    """run_trials_once: a policy file that differs only in its training record (as the
    model-size cell's HMM of the size BIC chose differs from the main policy) has the same
    behaviour digest, so its trial on the same seed runs once; the shared result is what
    running it gives (run here for real), under its own name.  A changed model is another
    behaviour and runs."""
    from forcelfd.app.experiments import shared_trials
    from forcelfd.app.replay import run_trials_once, trial_key
    from forcelfd.policy import Policy, behaviour_digest

    main = teach_policy / "policy.json"
    p = Policy.load(main)
    p.training = {**p.training, "note": "another training record"}
    p.save(tmp_path / "same.json")
    p.means = p.means + 1e-3
    p.save(tmp_path / "other.json")
    assert behaviour_digest(tmp_path / "same.json") == behaviour_digest(main) != behaviour_digest(tmp_path / "other.json")
    cfg = ReplayConfig(max_trial_s=1.5)
    seed = trial_seed(0, "share", 0)
    specs = [TrialSpec(ControllerSpec("policy", policy=str(main), name="GMRa"), 4, seed, cfg, labels={"cell": "a"}),
             TrialSpec(ControllerSpec("policy", policy=str(tmp_path / "same.json"), name="3 states"), 4, seed, cfg,
                       labels={"cell": "b"}),
             TrialSpec(ControllerSpec("policy", policy=str(tmp_path / "other.json"), name="other"), 4, seed, cfg),
             TrialSpec(ControllerSpec("policy", policy=str(main), name="GMRa"), 4, trial_seed(0, "share", 1), cfg)]
    assert trial_key(specs[0]) == trial_key(specs[1]) and len({trial_key(s) for s in specs}) == 3
    once = run_trials_once(specs, n_jobs=1, progress=False)
    each = [run_trial(s) for s in specs]
    assert once[1]["same_trial_as"] == {"controller": "GMRa", "cell": "a"} and once[1]["wall_s"] == 0.0
    assert shared_trials(once) == 1
    assert all("same_trial_as" not in r for i, r in enumerate(once) if i != 1)
    for a, b in zip(once, each):
        for r in (a, b):
            r.pop("wall_s"), r.pop("same_trial_as", None)
        assert a == b
    assert once[1]["controller"] == "3 states" and once[1]["cell"] == "b"


def test_the_results_say_how_a_trial_ends():
    """results.md's Fig. 16 text names the eventual limit and the stall rule, or its absence."""
    from forcelfd.app.experiments import trial_rule

    assert "60 s have passed" in trial_rule({"eventual_s": 60.0, "stall_s": 5.0})
    assert "nothing moved for 5 s" in trial_rule({"eventual_s": 60.0})  # a file from before the option
    assert "with no stall rule" in trial_rule({"eventual_s": 300.0, "stall_s": 0.0})


def test_results_record_the_libraries_they_ran_on():
    """An evaluation's results name the versions of the learning stack and of the simulated
    world (MuJoCo, Pinocchio, python-can, mcap): the same command and seed give the same trials
    only on the same versions, so a run that differs from an earlier one can be told apart by
    what it ran on.  Results written before this field read as they did."""
    import importlib.metadata as md

    from forcelfd.app.experiments import versions_line
    from forcelfd.bench import machine_info
    from forcelfd.provenance import LEARNING, WORLD, run_versions

    v = run_versions()
    assert set(LEARNING + WORLD) <= set(v) | {"forcelfd"} and "python" in v
    assert all(v[d] == md.version(d) for d in ("mujoco", "pin", "numpy", "hmmlearn"))
    line = versions_line({"versions": v})
    assert line.startswith("Libraries: python ") and f"mujoco {v['mujoco']}" in line
    assert versions_line({}) == ""
    assert machine_info()["versions"]["mujoco"] == v["mujoco"]  # forcelfd bench --json names them too
