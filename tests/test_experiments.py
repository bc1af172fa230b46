"""The diagnostics in experiments/, each run as a user runs it (a subprocess, small arguments)
on real parts: the wall-clock loop with the devices in their own process, a recorded session,
replay trials of a policy file (an untrained toy one: the scripts must read a policy, not
judge it) in the ball-in-box and pouring worlds, three recorded demonstrations trained at two
state counts.  And none of them, nor the loop benchmark, replaces an attribute to get what it
measures.

Budget: about 45 s of CPU on the 2-core machine."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from forcelfd.session import FORCE_CLOSE_PERIODS
from test_hooks import toy_policy

from forcelfd.app.replay import identify_payload_file
from forcelfd.app.teach import TeachConfig, TeachSession
from forcelfd.loop import STAGES
from forcelfd.policy import Policy
from forcelfd.stats import interval

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENTS = ROOT / "experiments"


def run(script: str, *args, timeout: float = 120.0) -> str:
    done = subprocess.run([sys.executable, str(EXPERIMENTS / script), *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Toy policies and each task's payload, identified once."""
    folder = tmp_path_factory.mktemp("experiments")
    return {"folder": folder,
            "ball": toy_policy("ball-in-box").save(folder / "ball.json"),
            "pour": toy_policy("pouring").save(folder / "pour.json"),
            "ball_payload": identify_payload_file(folder / "ball_payload.json", "ball-in-box", 0),
            "pour_payload": identify_payload_file(folder / "pour_payload.json", "pouring", 0)}


def test_every_experiment_is_in_the_readme_and_has_a_test():
    readme = (EXPERIMENTS / "README.md").read_text()
    tests = Path(__file__).read_text()
    for script in sorted(EXPERIMENTS.glob("*.py")):
        assert f"experiments/{script.name}" in readme, f"{script.name} is not in experiments/README.md"
        assert f'"{script.name}"' in tests, f"{script.name} has no smoke test here"


@pytest.mark.parametrize("script", ["bic_ess.py", "learners_rmse.py", "tremor_band.py", "pouring_states.py",
                                    "stage_windows.py", "trace_summary.py", "zeta_resolution.py"])
def test_a_file_that_is_not_there_is_one_line(tmp_path, script):
    """Each diagnostic that reads a file says so in one line and exits non-zero when the file
    is missing or is not what it reads (a text file), as the commands do (they gave tracebacks)."""
    text = tmp_path / "notes.txt"
    text.write_text("# not a session, a trace or a policy\n")
    for path in (tmp_path / "missing.mcap", text):
        done = subprocess.run([sys.executable, str(EXPERIMENTS / script), str(path)], capture_output=True,
                              text=True, timeout=60, cwd=ROOT)
        assert done.returncode != 0 and len(done.stderr.strip().splitlines()) == 1, (path.name, done.stderr[-600:])


def test_no_experiment_replaces_an_attribute():
    """What the diagnostics measure comes through the public hooks: no assignment to a private
    attribute, to an attribute of an imported module or class, and no setattr."""
    for path in [*EXPERIMENTS.glob("*.py"), ROOT / "forcelfd" / "bench" / "loop.py"]:
        tree = ast.parse(path.read_text())
        imported = {a.asname or a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, (ast.Import, ast.ImportFrom))
                    for a in n.names}
        for node in ast.walk(tree):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
                assert node.func.id != "setattr", f"{path.name}:{node.lineno} setattr"
            targets = node.targets if isinstance(node, ast.Assign) else \
                [node.target] if isinstance(node, (ast.AugAssign, ast.AnnAssign)) else []
            for t in targets:
                for a in ast.walk(t):
                    if isinstance(a, ast.Attribute):
                        assert not a.attr.startswith("_"), f"{path.name}:{node.lineno} assigns {a.attr}"
                        base = a.value
                        assert not (isinstance(base, ast.Name) and base.id in imported), \
                            f"{path.name}:{node.lineno} patches {base.id}.{a.attr}"


def test_loop_overruns():
    """One second of the bench's main wiring (normal priority: the machine is shared): every
    overrun is listed with the cycle before, whose work ends no earlier than its stages."""
    r = json.loads(run("loop_overruns.py", "--seconds", 1, "--normal-priority", "--json"))
    assert r["cycles"] == 1000 and set(r["stages_us"]) == set(STAGES)
    assert all(0 < v["p50"] <= v["p99"] for v in r["stages_us"].values())
    assert r["overruns"] == len(r["overrun_cycles"])
    assert r["missed_deadlines"] == sum(o["skipped"] for o in r["overrun_cycles"])
    spans = r["spans"]
    assert spans["slack writer"]["runs"] == r["cycles"] - 1  # the writer steps on every wait after the first
    assert 0 < spans["prefetch"]["runs"] <= r["cycles"] - 1
    # 50 ms chunks, each closed in a slack that fits it or at the latest after FORCE_CLOSE_PERIODS
    # periods (a busy machine defers closes, so that bound, not one close per chunk period)
    assert spans["chunk close"]["runs"] >= r["cycles"] // (50 * FORCE_CLOSE_PERIODS) - 1
    for o in r["overrun_cycles"]:
        b = o["cycle_before"]
        assert o["skipped"] >= 1
        if "work_done_after_deadline_us" in b:  # the wait began after the cycle's stages ended
            assert b["work_done_after_deadline_us"] >= sum(b[s] for s in STAGES) - 0.5


def test_stage_windows(tmp_path):
    """A simulated session with its stage times in host time: windows of 400 cycles after the
    first 100, each median below its p99, correlations in [-1, 1]."""
    path = tmp_path / "s.mcap"
    with TeachSession(TeachConfig(seed=0), out=path) as s:
        s.loop.stage_time_ns = time.perf_counter_ns
        s.record(1, max_cycles=1300)
    r = json.loads(run("stage_windows.py", path, "--window", 400, "--skip", 100, "--json"))
    assert [w["first_cycle"] for w in r["windows"]] == [100, 500, 900]
    for w in r["windows"]:
        assert 0 < w["compute_p50"] <= w["compute_p99"] and 0 < w["force_p50"] <= w["force_p99"]
    lo, hi = r["compute_p50_range_us"]
    assert 0 < lo <= hi and all(-1 <= r[k] <= 1 for k in ("corr_read_compute", "corr_write_compute"))


def test_profile_cycle():
    """A short teacher trial: the stages add up to about the cycle, and the profile ranks the
    functions of the cycle (the world's step among them) per cycle."""
    r = json.loads(run("profile_cycle.py", "teacher", "--seconds", 0.3, "--top", 40, "--json"))
    st = r["stage_us"]
    assert r["cycles"] >= 290 and set(STAGES) <= set(st) and st["cycle"] > 0
    assert 0.5 * st["cycle"] < sum(st[s] for s in STAGES) + st["outside_stages"] < 2 * st["cycle"]
    names = [row["function"] for row in r["top_self_us_per_cycle"]]
    assert any("mj_step" in n for n in names) and len(names) == 40
    assert all(row["self_us"] <= row["cumulative_us"] for row in r["top_self_us_per_cycle"])


def test_trace_trial_and_summary(files):
    out = files["folder"] / "trace.npz"
    res = json.loads(run("trace_trial.py", files["ball"], 5, out, 0.05, -0.03, "--payload", files["ball_payload"],
                         "--max-trial-s", 0.5))
    assert res["start_xy"] == [0.05, -0.03] and res["outcome"] == "timeout" and res["duration_s"] == 0.5
    d = np.load(out)
    n = len(d["t"])
    assert n >= 20 and all(len(d[k]) == n for k in ("q", "x", "y", "dq", "alpha", "conf", "novelty", "hold", "ball", "qt"))
    np.testing.assert_allclose(np.diff(d["t"]), 0.02, atol=1e-9)  # a tick every 20 ms of world time
    np.testing.assert_allclose(d["alpha"].sum(axis=1), 1.0, atol=1e-9)
    assert np.all((d["novelty"] >= 0) & (d["novelty"] <= 1))
    R = d["Rb"]
    np.testing.assert_allclose(np.einsum("nji,njk->nik", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
    moved = ~d["hold"][:-1]
    np.testing.assert_allclose(np.diff(d["qt"], axis=0)[moved], d["dq"][:-1][moved] * 0.02, atol=1e-12)
    lines = run("trace_summary.py", out, "--rows", 5).splitlines()
    assert len(lines) == len(range(0, n, max(1, n // 5))) and all(line.startswith("t ") for line in lines)


def test_trace_trial_of_the_teacher(files):
    """``teacher`` for POLICY: the scripted teacher's trial, logged every 20 ms of world time
    (t, q, ball, box orientation), enough for ``trace_summary.py --passes``."""
    out = files["folder"] / "trace_teacher.npz"
    res = json.loads(run("trace_trial.py", "teacher", 5, out, 0.05, -0.03, "--payload", files["ball_payload"],
                         "--max-trial-s", 0.5))
    assert res["start_xy"] == [0.05, -0.03] and res["duration_s"] <= 0.5
    d = np.load(out)
    n = len(d["t"])
    assert n >= 20 and all(len(d[k]) == n for k in ("q", "ball", "Rb"))
    np.testing.assert_allclose(np.diff(d["t"]), 0.02, atol=1e-9)
    np.testing.assert_allclose(d["ball"][0][:2], [0.05, -0.03], atol=2e-3)  # it starts where it was put
    R = d["Rb"]
    np.testing.assert_allclose(np.einsum("nji,njk->nik", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
    assert json.loads(run("trace_summary.py", out, "--passes", "--json"))["passes"] == []  # not at the hole yet


TOY_DRINK = (500, 7, "--max-trial-s", 1.0)  # pouring_trace.py's drink for the toy and the teacher


@pytest.fixture(scope="module")
def toy_drink(files):
    """The toy pouring policy's traced drink: (the printed line, the trace file)."""
    out = files["folder"] / "pour.npz"
    return run("pouring_trace.py", files["pour"], *TOY_DRINK, "--payload", files["pour_payload"], "--out", out), out


def test_pouring_trace(files, toy_drink):
    text, out = toy_drink
    r = json.loads(text)
    assert r["fill_ml"] == 500.0 and r["outcome"] == "timeout" and 0 <= r["left_at_return_ml"] <= 500.0
    d = np.load(out)
    n = len(d["t_0"])
    assert n >= 45 and all(len(d[f"{k}_0"]) == n for k in ("q6", "qt6", "left", "poured", "alpha", "x", "dfz"))
    assert np.all(d["poured_0"] <= d["left_0"] + 1e-9)  # what is in the glass has left the bottle
    x, names = d["x_0"], Policy.load(files["pour"]).input_names
    np.testing.assert_allclose(d["dfz_0"], x[:, names.index("Fz")] - x[:, names.index("Fz@start")])
    assert np.all(x[:, names.index("Fz@start")] == x[0, names.index("Fz@start")])  # the drink's start, kept
    k = int(np.argmin(np.abs(d["t_0"] - r["return_s"])))
    assert r["q6_at_return"] == round(float(d["q6_0"][k]), 3)


def replay_json(path, policy, *args):
    """A `forcelfd replay --json` run into ``path`` (the CLI, as a user runs it)."""
    done = subprocess.run([sys.executable, "-m", "forcelfd", "replay", str(policy), "--no-record", "--json", "--jobs", "1",
                           *map(str, args)], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-2000:]
    path.write_text(done.stdout)
    return path


def test_multimap_closed_loop(files, toy_drink):
    """Short real runs (a toy policy's GMRa and GMR on the same trials, its drinks; the scripted
    teacher's and the toy's traced drink): the counts are the files' own, the paired counts the
    discordant trials, the teacher difference the traces' difference; runs of other trials are
    refused in one line; the figures are written."""
    f = files["folder"]
    ball = ["--positions", "random", "--trials", 2, "--max-trial-s", 0.3, "--payload", files["ball_payload"]]
    a = replay_json(f / "a.json", files["ball"], *ball, "--seed", 3)
    b = replay_json(f / "b.json", files["ball"], *ball, "--seed", 3, "--regression", "gmr")
    other = f / "o.json"  # the same run, renumbered: other trials
    moved = json.loads(a.read_text())
    for r in moved["trials"]:
        r["seed"] += 1
    other.write_text(json.dumps(moved))
    pour = ["--task", "pouring", "--fill-ml", "450,250", "--trials", 2, "--max-trial-s", 0.4, "--seed", 3,
            "--payload", files["pour_payload"]]
    pa = replay_json(f / "pa.json", files["pour"], *pour)
    (f / "rt.jsonl").write_text(run("pouring_trace.py", "teacher", *TOY_DRINK, "--payload", files["pour_payload"]))
    (f / "rp.jsonl").write_text(toy_drink[0])
    doc = json.loads(run("multimap_closed_loop.py", "--ball", "random", "GMRa", a, "--ball", "random", "GMR", b,
                         "--pour", "GMRa", pa, "--pour", "again", pa, "--returns", "teacher", f / "rt.jsonl",
                         "--returns", "toy", f / "rp.jsonl", "--figures", f / "mm", "--json"))
    ta, tb = (json.loads(p.read_text())["trials"] for p in (a, b))
    rows = doc["ball"]["random"]
    assert rows["GMRa"]["eventually"]["k"] == sum(r["success"] for r in ta)
    assert rows["GMR"]["eventually"]["n"] == 2 and rows["GMRa"]["eventually"]["ci95"] == interval(
        rows["GMRa"]["eventually"]["k"], 2)
    pr = rows["GMR"]["paired"]
    assert pr["only_reference"] == sum(x["success"] and not y["success"] for x, y in zip(ta, tb))
    assert pr["only_model"] == sum(y["success"] and not x["success"] for x, y in zip(ta, tb)) and 0 <= pr["p_two_sided"] <= 1
    tp = json.loads(pa.read_text())["trials"]
    assert doc["pouring"]["GMRa"]["poured_mean_ml"] == pytest.approx(np.mean([r["poured_ml"] for r in tp]))
    assert set(doc["pouring"]["GMRa"]["per_level"]) == {"450", "250"}
    assert doc["pouring"]["again"]["paired"] == {"only_reference": 0, "only_model": 0, "p_two_sided": 1.0}
    rt, rp = (json.loads((f / n).read_text()) for n in ("rt.jsonl", "rp.jsonl"))
    back = [r["outcome"] in ("success", "missed") for r in (rt, rp)]  # the 1 s drinks time out: no return
    assert [doc["returns"][m]["returned"] for m in ("teacher", "toy")] == back
    assert doc["returns"]["toy"]["vs_teacher"]["n"] == int(all(back))
    import importlib.util

    spec = importlib.util.spec_from_file_location("mcl", EXPERIMENTS / "multimap_closed_loop.py")
    mcl = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mcl)
    came = [r | {"outcome": "missed"} for r in (rt, rp)]  # the same lines, as if both had come back
    vs = mcl.returns_case({"teacher": [came[0]], "toy": [came[1]]})["toy"]["vs_teacher"]
    assert vs["n"] == 1 and vs["left_ml_mean"] == pytest.approx(rp["left_at_return_ml"] - rt["left_at_return_ml"])
    assert vs["return_s_mean"] == pytest.approx(rp["return_s"] - rt["return_s"])
    for name in ("mm_ball_in_box.png", "mm_pouring.png"):
        assert (f / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    done = subprocess.run([sys.executable, str(EXPERIMENTS / "multimap_closed_loop.py"), "--ball", "random", "GMRa", str(a),
                           "--ball", "random", "other", str(other)], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert done.returncode == 2 and done.stderr.count("\n") == 1 and "not the reference's trials" in done.stderr


def test_pouring_states(files):
    p = Policy.load(files["pour"])
    lines = run("pouring_states.py", files["pour"]).splitlines()
    assert len(lines) == len(p.means)
    dx = len(p.input_names)
    for s, line in enumerate(lines):
        step = p.means[s, dx + 5] * p.output_scale[5] + p.output_mean[5]
        assert line.startswith(f"state {s}:") and f"q6 step {step:+.4f}" in line
        assert f"self {p.transmat[s, s]:.4f}" in line
        assert f"logdet {np.linalg.slogdet(p.covars[s][:dx, :dx])[1]:.1f}" in line


@pytest.fixture(scope="module")
def bib3(files):
    """Three recorded ball-in-box demonstrations."""
    session = files["folder"] / "bib.mcap"
    with TeachSession(TeachConfig(seed=0), out=session) as s:
        s.record(3)
    return session


def test_bic_ess(files, bib3):
    """Three ball-in-box demonstrations, two state counts: each criterion is its formula of the
    printed likelihood, parameters, T and tau, and picks its smallest."""
    session = bib3
    out = files["folder"] / "bic.json"
    run("bic_ess.py", session, "--states", "2-3", "--frames", "base", "--jobs", 1, "--json", out)
    (m,) = json.loads(out.read_text())
    assert m["frame"] == "base" and m["demos"] == 3 and m["states"] == [2, 3]
    assert m["T"] == sum(m["lengths"]) and m["T_eff"] == pytest.approx(m["T"] / m["tau"], abs=0.2)
    logl, p, T, tau = np.array(m["log_likelihood"]), np.array(m["n_params"]), m["T"], m["tau"]
    np.testing.assert_allclose(m["bic"], -2 * logl + p * np.log(T), atol=0.25)
    np.testing.assert_allclose(m["bic_ess"], -2 * logl / tau + p * np.log(T / tau), atol=0.5)
    assert m["choices"] == {"bic": m["states"][int(np.argmin(m["bic"]))],
                            "bic-ess": m["states"][int(np.argmin(m["bic_ess"]))]}


def _ar1(rng, n, a=0.95):
    """A unit-variance AR(1) series (integrated autocorrelation time (1 + a) / (1 - a))."""
    e = rng.normal(size=n) * np.sqrt(1 - a * a)
    x = np.empty(n)
    x[0] = rng.normal()
    for t in range(1, n):
        x[t] = a * x[t - 1] + e[t]
    return x


def test_zeta_resolution_floor_on_a_known_case():
    """Two relevant inputs and one independent of the output, all slowly varying: the plug-in
    MI of the independent one is the estimator's floor (it grows with the bins), the
    circular-shift floor takes it back to about zero, and its plug-in zeta rises with the bins
    while the corrected one stays near zero."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("zeta_resolution", EXPERIMENTS / "zeta_resolution.py")
    zr = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(zr)
    rng = np.random.default_rng(3)
    n = 6000
    a, b, c = _ar1(rng, n), _ar1(rng, n), _ar1(rng, n)
    X = np.column_stack([a, b, c])
    Y = np.column_stack([np.tanh(2 * a) + 0.5 * b + 0.3 * _ar1(rng, n)])
    shifts = zr.shifts_for(n, 10, 0)
    coarse, fine = (zr.readings(X, Y, bins, shifts, ["a", "b", "c"]) for bins in (8, 40))
    for row in (coarse, fine):
        assert row["plug-in"]["selected"] == ["a", "b", "c"]
        plug, corrected = row["plug-in"]["relevance"]["c"], row["null-subtracted"]["relevance"]["c"]
        assert plug > 0.004 and abs(corrected) < 0.25 * plug
        assert row["floor_relevance"]["a"] < row["plug-in"]["relevance"]["a"] / 3
    assert fine["floor_relevance"]["c"] > 2 * coarse["floor_relevance"]["c"]
    assert fine["plug-in"]["zeta"][1] > coarse["plug-in"]["zeta"][1] + 0.02
    assert abs(fine["null-subtracted"]["zeta"][1]) < 0.5 * fine["plug-in"]["zeta"][1]


def test_zeta_resolution_on_a_session(bib3):
    """The command on a recorded session: its own check against forcelfd.mifs passes and the
    plug-in reading is the selection MIFS-U makes with k = 3 on the same bins."""
    from forcelfd.dataset import DatasetConfig, load_sessions
    from forcelfd.mifs import MIFSConfig, select_inputs

    (m,) = json.loads(run("zeta_resolution.py", bib3, "--bins", "8,14", "--shuffles", 2, "--json"))
    ds = load_sessions([bib3], DatasetConfig(task="ball-in-box", wrench_frame="base"))
    ref = select_inputs(ds.candidates(), ds.targets(), MIFSConfig(k=3, bins=14), ds.candidate_names, ds.target_names)
    assert m["demos"] == 3 and [r["bins"] for r in m["rows"]] == [8, 14]
    assert m["rows"][1]["plug-in"]["selected"] == ref.selected_names
    assert m["rows"][1]["plug-in"]["zeta"] == pytest.approx(ref.zeta, abs=1e-4)
    # a missing file: test_a_file_that_is_not_there_is_one_line; a bin count below 2 here
    done = subprocess.run([sys.executable, str(EXPERIMENTS / "zeta_resolution.py"), str(bib3), "--bins", "1,8"],
                          capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert done.returncode != 0 and len(done.stderr.strip().splitlines()) == 1, done.stderr


def test_tremor_band(files):
    """The band-pass is a measurement: a 9 Hz sine of amplitude A keeps rms |H(9 Hz)|^2 A / sqrt(2)
    (the Butterworth response, squared by the forward-backward pass: scipy's own sosfreqz) and
    a 2 Hz one almost none; on a recorded session every printed rms is finite."""
    import re

    from scipy import signal

    import importlib.util

    spec = importlib.util.spec_from_file_location("tremor_band", EXPERIMENTS / "tremor_band.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    t = np.arange(0, 40.0, 1e-3)[:, None]  # long: the filter's end transient (about 0.5 s) is 1 % of it
    s, n = mod.band_rms(np.hstack([0.3 * np.sin(2 * np.pi * 9 * t), 0.3 * np.sin(2 * np.pi * 2 * t)]), 1000.0)
    rms = np.sqrt(s / n)
    _, h = signal.sosfreqz(signal.butter(4, (7.0, 12.0), btype="bandpass", fs=1000.0, output="sos"), [9.0], fs=1000.0)
    assert rms[0] == pytest.approx(abs(h[0]) ** 2 * 0.3 / np.sqrt(2), rel=0.01) and rms[1] < 0.01 * 0.3
    session = files["folder"] / "tremor.mcap"
    with TeachSession(TeachConfig(seed=1), out=session) as sess:
        sess.record(1)
    out = run("tremor_band.py", session)
    values = [float(v) for v in re.findall(r"(?:[FT][xyz]|q\d) ([0-9.e+-]+)", out)]
    assert len(values) == 12 and all(np.isfinite(v) and v >= 0 for v in values)


def test_multimap_offline():
    """One seed of each case, few sweeps: ROGER holds the square root's branches (purity and
    distance to the nearest branch), GMR averages them, and GMRa tells the aliased phases apart
    where GMR cannot (the invariants the results table rests on, not its figures)."""
    doc = json.loads(run("multimap_offline.py", "--seeds", "1", "--hdp-iter", "6", "--json", timeout=180))
    sq, al = doc["square_root"]["summary"], doc["aliasing"]["summary"]
    assert doc["square_root"]["purity_min"] >= 0.95
    assert sq["ROGER"]["mean"][0] < 0.2 < 1.0 < sq["GMR"]["mean"][0]
    assert al["GMRa"]["mean"][1] < 0.3 < 0.8 < al["GMR"]["mean"][1]
    assert set(al) == {"GMRa", "GMR", "HDP switch", "HDP GMRa", "ROGER", "ROGER, told the outputs"}


def test_learners_rmse(files):
    """Four ball-in-box demonstrations, every second held out: the three learners' RMSE on the
    held-out samples, finite and positive, over the samples the held-out demonstrations hold."""
    from forcelfd.dataset import DatasetConfig, load_sessions

    session = files["folder"] / "rmse.mcap"
    with TeachSession(TeachConfig(seed=2), out=session) as s:
        s.record(4)
    out = files["folder"] / "rmse.json"
    printed = run("learners_rmse.py", session, "--holdout", 2, "--states", 2, "--json", out)
    m = json.loads(out.read_text())
    demos = load_sessions([session], DatasetConfig(task="ball-in-box")).demos
    assert m["train_demos"] == 2 and m["held_out_demos"] == 2
    assert m["held_out_samples"] == len(demos[1]) + len(demos[3])
    assert set(m["rmse"]) == {"gmra", "gmr", "sogp"}
    assert all(0 < v < 1 for v in m["rmse"].values())
    for name, v in m["rmse"].items():
        per = np.array(list(m["rmse_per_output"][name].values()))
        assert v == pytest.approx(np.sqrt(np.mean(per ** 2)), rel=1e-4)  # the mean over outputs
        assert f"{name:5s} RMSE {v:.5f}" in printed


def test_hole_passes_recovers_a_constructed_pass(tmp_path):
    """A ball sliding along the hole wall at 100 mm/s through the hole's mouth, level box: one
    pass, its speed and duration recovered, and it does not count as leaving."""
    from forcelfd.tasks.ball_in_box import BallInBoxConfig

    c = BallInBoxConfig()
    x_wall = c.interior_m[0] / 2 - c.ball_diameter_m / 2
    t = np.arange(0.0, 2.0, 0.02)
    ball = np.c_[np.full_like(t, x_wall), -0.1 + 0.1 * t, np.full_like(t, c.ball_diameter_m / 2)]
    Rb = np.broadcast_to(np.eye(3), (len(t), 3, 3))
    out = tmp_path / "pass.npz"
    np.savez(out, t=t, ball=ball, Rb=Rb, dq=np.zeros((len(t), 6)), alpha=np.ones((len(t), 1)),
             result=json.dumps({"outcome": "timeout"}))
    r = json.loads(run("trace_summary.py", out, "--passes", "--json"))
    half = (c.hole_width_m - c.ball_diameter_m) / 2
    assert r["outcome"] == "timeout" and len(r["passes"]) == 1
    p = r["passes"][0]
    assert p["speed_along_wall_mm_s"] == pytest.approx(100.0, abs=0.1) and p["left"] is False
    assert abs(p["ticks"] * 0.02 * 0.1 - 2 * half) <= 0.1 * 0.02 + 1e-12  # the mouth's span at 0.1 m/s
    assert p["slope_to_hole_deg"] == pytest.approx(0.0, abs=1e-9)


def test_paired_success(tmp_path):
    """Two runs paired by trial index: the counts within the limit, McNemar on the discordant
    pairs, only the trials both runs hold from index 0 without a gap, and a start that
    differs refused."""
    ref = [{"index": i, "success": True, "time_s": 5.0 + i, "start_xy": [0.01 * i, 0.0]} for i in range(8)]
    cand = [dict(r, success=i % 3 != 0) for i, r in enumerate(ref)]
    cand[1]["time_s"] = 30.0  # a success after the limit
    (tmp_path / "ref.json").write_text(json.dumps({"trials": ref}))
    (tmp_path / "cand.json").write_text(json.dumps({"trials": cand[:6] + cand[7:]}))  # trial 6 missing
    doc = json.loads(run("paired_success.py", tmp_path / "ref.json", tmp_path / "cand.json", "--limit-s", 20, "--json"))
    assert doc["n"] == 6 and doc["unpaired_left_out"] == {"reference": 2, "candidate": 1}
    assert doc["reference"]["k"] == 6 and doc["candidate"]["k"] == 3  # 0 and 3 failed, 1 too late
    assert doc["mcnemar"]["only_a"] == 0 and doc["mcnemar"]["only_b"] == 3
    assert doc["mcnemar"]["p_two_sided"] == pytest.approx(0.25)
    assert doc["ratio"]["value"] == pytest.approx(0.5) and doc["ratio"]["shown"] is False
    cand[2]["start_xy"] = [0.5, 0.5]
    (tmp_path / "cand.json").write_text(json.dumps({"trials": cand}))
    done = subprocess.run([sys.executable, str(EXPERIMENTS / "paired_success.py"), str(tmp_path / "ref.json"),
                           str(tmp_path / "cand.json")], capture_output=True, text=True, cwd=ROOT)
    assert done.returncode != 0 and "not paired" in done.stderr


def test_hole_capture():
    r = json.loads(run("hole_capture.py", "--roll", "0.05", "--steps", "3", "--drops", "0.005", "--json"))
    t = r["thresholds"][0]
    lo, hi = t["launch_mm_s"]
    assert t["roll_rad"] == 0.05 and 0 < lo < hi
    # the two models: an impact that stops the ball's run catches it at higher speeds than none
    assert 0 < t["kinematic_mm_s"] < t["inelastic_corner_mm_s"]
    if t["edge_speed_mm_s"] is not None:  # a launch that left: it slowed a little on the way
        assert 0 < t["edge_speed_mm_s"] <= hi
    e = r["restitution"][0]
    # a 5 mm drop hits at sqrt(2 g h), within the contact's settling
    assert e["impact_mm_s"] == pytest.approx(1e3 * (2 * 9.81 * 0.005) ** 0.5, rel=0.05)
    assert 0 <= e["e"] < 1


def test_switch_stalls(files, tmp_path):
    """An HDP-HMM policy with SOGP experts (trained briefly on synthetic demonstrations), one
    short recorded replay trial: the script replays its inputs to the recorded commands and
    reports the last second's states, variance ratio (>= 1: the noise is its floor) and speeds."""
    from forcelfd.bench.learn import synthetic_ball_in_box
    from forcelfd.dataset import DatasetConfig, load_sessions
    from forcelfd.hdphmm import HDPConfig
    from forcelfd.learn import TrainSettings, train
    from forcelfd.mifs import MIFSConfig
    from test_train import _write_session

    demos = synthetic_ball_in_box(seed=3, n_demos=2, speed=1.0)
    ds = load_sessions([_write_session(tmp_path / "demos.mcap", demos)], DatasetConfig(task="ball-in-box"))
    s = TrainSettings(mifs=MIFSConfig(k=2), model="hdp", regression="switch", hdp=HDPConfig(n_iter=20, burn_in=5))
    policy = train(ds, s).policy.save(tmp_path / "sogp.json")
    lin = train(ds, TrainSettings(mifs=MIFSConfig(k=2), model="hdp", regression="switch", expert="linear",
                                  hdp=HDPConfig(n_iter=20, burn_in=5))).policy.save(tmp_path / "linear.json")
    rep = subprocess.run([sys.executable, "-m", "forcelfd", "replay", str(policy), "--trials", "1", "--positions", "4",
                          "--max-trial-s", "1.0", "--payload", str(files["ball_payload"]), "--out", str(tmp_path / "t"),
                          "--seed", "3", "--json"], capture_output=True, text=True, timeout=180, cwd=ROOT)
    assert rep.returncode == 0, rep.stderr[-2000:]
    trial = sorted((tmp_path / "t").glob("*.mcap"))
    (row,) = json.loads(run("switch_stalls.py", policy, *trial, "--other", lin, "--json"))
    assert row["replayed_equals_recorded"] and row["ticks"] >= 40
    assert row["tail_states"] and all(0 <= k < Policy.load(policy).n_states for k in row["tail_states"])
    assert row["tail_var_over_noise"] >= 1.0 and row["tail_speed"] >= 0 and row["other_tail_speed"] >= 0


def test_demo_phases(files, tmp_path):
    """Two demonstrations recorded again with the teacher's phase: the same records as
    ``forcelfd teleop``'s session of that seed, phases in the teacher's order, and a policy's
    forward variable read at every tick of them."""
    check = tmp_path / "two.mcap"
    session = TeachSession(TeachConfig(seed=3), out=check)
    try:
        session.record(2)
    finally:
        session.close()
    r = json.loads(run("demo_phases.py", 3, "--demos", 2, "--check", check, "--policy", files["ball"], "--json"))
    assert r["same_records_as_check"] is True and r["summary"]["demonstrations"] == 2
    order = ["wait", "to_wall", "along_wall", "done"]
    for d in r["per_demo"]:
        phases = [c["phase"] for c in d["changes"]]
        assert phases[0] == "wait" and all(p in order for p in phases)
        assert [c["t_s"] for c in d["changes"]] == sorted(c["t_s"] for c in d["changes"])
    fv = r["forward_variable"]
    assert str(fv["start_state"]) in fv["states"]
    ticks = sum(v["ticks"] for v in fv["states"].values())
    seconds = sum(d["duration_s"] for d in r["per_demo"])
    assert seconds * 50 <= ticks <= (seconds + 2 * 0.2) * 50 + 4  # a tick every 20 ms, the 0.2 s tails too
    with_return = r["summary"]["demonstrations_with_a_return"]
    assert 0 <= with_return <= 2 and r["summary"]["returns"] >= with_return


def test_compare_trees_refuses_an_unknown_revision():
    """Its bad input in one line (the run itself: tests/test_compare_trees.py)."""
    done = subprocess.run([sys.executable, str(EXPERIMENTS / "compare_trees.py"), "--base", "no-such-rev-27"],
                          capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert done.returncode == 1 and done.stdout == ""
    assert done.stderr.startswith("compare_trees: cannot take 'no-such-rev-27' from git") and done.stderr.count("\n") == 1
