"""CLS low-pass design, streaming FIR and vibration-frequency estimate (forcelfd.filters).

References are independent of the code under test: scipy.signal (freqz, group_delay,
lfilter, lfilter_zi), the closed-form least-squares taps, and a QP solved by scipy.optimize
with the integral objective computed by Gauss-Legendre quadrature.
"""

import json

import numpy as np
import pytest
from scipy import optimize, signal

from forcelfd import cli
from forcelfd.errors import ConfigError, DataError, DesignError
from forcelfd.filters import (
    FilterConfig,
    StreamingFIR,
    design_cls_lowpass,
    estimate_fundamental,
    ls_lowpass,
)

FS = 1000.0


@pytest.fixture(scope="module")
def default_design():
    return design_cls_lowpass()


def amplitude(taps, f_hz, fs=FS):
    """Zero-phase amplitude from scipy's freqz (independent of the design's own basis)."""
    _, h = signal.freqz(taps, 1.0, worN=f_hz, fs=fs)
    return np.real(h * np.exp(1j * np.pi * f_hz / fs * (len(taps) - 1)))


# ----------------------------------------------------------------------------- design


@pytest.mark.parametrize(
    "order, cutoff_hz, dp, ds",
    [
        (75, 7.5, 0.01, 0.01),  # the paper's design (type II)
        (76, 7.5, 0.01, 0.01),  # odd length (type I)
        (60, 150.0, 0.02, 0.008),  # a resolvable passband with ripples in it
        (41, 100.0, 0.001, 1e-4),
        (10, 7.5, 0.01, 1e-6),  # tiny stopband at low order: met with a very wide transition
    ],
)
def test_design_meets_bounds_outside_its_transition(order, cutoff_hz, dp, ds):
    d = design_cls_lowpass(order, cutoff_hz, FS, dp, ds)
    f = np.linspace(0, FS / 2, 40001)
    a = amplitude(d.taps, f)
    slack = 1e-5  # of the band's deviation: the exchange stops at 1e-6
    pb, sb = f <= d.passband_edge_hz, f >= d.stopband_edge_hz
    assert np.max(np.abs(a[pb] - 1)) <= dp * (1 + slack)
    assert np.max(np.abs(a[sb])) <= ds * (1 + slack)
    assert 1 - dp * (1 + slack) <= np.sum(d.taps) <= 1 + dp * (1 + slack)  # DC, exactly
    # the transition contains the cutoff and the response falls monotonically across it
    assert d.passband_edge_hz <= cutoff_hz <= d.stopband_edge_hz
    tr = (f > d.passband_edge_hz) & (f < d.stopband_edge_hz)
    assert np.all(np.diff(a[tr]) < 0)


def test_taps_are_symmetric_and_group_delay_is_half_the_order(default_design):
    d = default_design
    assert d.taps.shape == (76,) and np.array_equal(d.taps, d.taps[::-1])
    f = np.linspace(0.1, 20.0, 50)  # where the response is far from zero
    _, gd = signal.group_delay((d.taps, [1.0]), w=f, fs=FS)
    assert np.allclose(gd, 37.5, atol=1e-6)
    assert d.group_delay_samples == 37.5 and d.figures()["group_delay_ms"] == 37.5
    odd = design_cls_lowpass(76)
    assert np.array_equal(odd.taps, odd.taps[::-1]) and odd.group_delay_samples == 38


def closed_form_ls(n_taps, wo):
    """Least-squares fit to the ideal low-pass over [0, pi], no transition band."""
    if n_taps % 2 == 0:  # type II
        k = np.arange(1, n_taps // 2 + 1) - 0.5
        b = 2 * np.sin(k * wo) / (np.pi * k)
        return np.concatenate([b[::-1], b]) / 2
    k = np.arange(1, n_taps // 2 + 1)
    a = 2 * np.sin(k * wo) / (np.pi * k)
    return np.concatenate([a[::-1] / 2, [wo / np.pi], a / 2])


@pytest.mark.parametrize("order", [75, 76])
def test_loose_bounds_reduce_to_the_least_squares_solution(order):
    wo = 2 * np.pi * 7.5 / FS
    ref = closed_form_ls(order + 1, wo)
    d = design_cls_lowpass(order, 7.5, FS, dp=0.1, ds=0.2)
    assert d.iterations == 0
    assert np.allclose(d.taps, ref, rtol=0, atol=1e-15)
    assert np.allclose(ls_lowpass(order, 7.5, FS), ref, rtol=0, atol=1e-15)


def test_dc_is_held_in_the_passband_where_the_published_rule_loses_it(default_design):
    # The least-squares fit itself is about 4.5 % low at DC at this narrow cutoff ...
    assert np.sum(closed_form_ls(76, 2 * np.pi * 7.5 / FS)) < 0.96
    # ... and checking maxima only against the upper bound (fircls1 / cl2bp) lets the
    # stopband constraints pull DC further down, far outside 1 - dp (FACTS.md: 0.81).
    published = design_cls_lowpass(rule="published")
    assert np.sum(published.taps) < 0.85
    assert abs(np.sum(default_design.taps) - 1) <= 0.01 * (1 + 1e-9)


def test_default_is_set_by_its_bounds_not_by_its_cutoff(default_design):
    # Every one of the 38 coefficients is held by an active bound, so moving the cutoff
    # within the band it cannot resolve does not change the filter (docs/filters.md).
    assert default_design.constrained_hz.size == 38
    assert np.allclose(design_cls_lowpass(cutoff_hz=5.0).taps, default_design.taps, rtol=0, atol=1e-9)


def qp_reference(d, n_grid=300):
    """The same problem as a QP solved by SLSQP: the integral squared error (Gauss-Legendre
    on [0, wo] and [wo, pi], exact for these trigonometric polynomials) over the free taps,
    with 1 +/- dp on a grid below the passband edge and +/- ds on a grid above the stopband
    edge, both grids also holding the design's own constrained frequencies.  If the design
    is feasible and optimal, it is this QP's unique optimum."""
    n = d.taps.size
    half = (n + 1) // 2
    k = (n - 1) / 2 - np.arange(half)  # cosine frequency of each free tap
    rows = lambda w: np.where(k == 0, 1.0, 2.0) * np.cos(np.outer(w, k))  # noqa: E731
    wo = 2 * np.pi * d.cutoff_hz / FS
    x, g = np.polynomial.legendre.leggauss(300)
    q, lin = np.zeros((half, half)), np.zeros(half)
    for lo, hi, target in ((0.0, wo, 1.0), (wo, np.pi, 0.0)):
        sw = np.sqrt(g * (hi - lo) / 2 / np.pi)
        r = rows((hi - lo) / 2 * x + (hi + lo) / 2) * sw[:, None]
        q, lin = q + r.T @ r, lin + r.T @ (target * sw)
    wc = 2 * np.pi * d.constrained_hz / FS
    w_pb = np.union1d(np.linspace(0, 2 * np.pi * d.passband_edge_hz / FS, n_grid // 4), wc[wc < wo])
    w_sb = np.union1d(np.linspace(2 * np.pi * d.stopband_edge_hz / FS, np.pi, n_grid), wc[wc > wo])
    c = np.vstack([rows(w_pb), rows(w_sb)])
    lo_b = np.concatenate([np.full(w_pb.size, 1 - d.dp), np.full(w_sb.size, -d.ds)])
    up_b = np.concatenate([np.full(w_pb.size, 1 + d.dp), np.full(w_sb.size, d.ds)])
    cons = [{"type": "ineq", "fun": lambda v: np.concatenate([c @ v - lo_b, up_b - c @ v]),
             "jac": lambda v: np.vstack([c, -c])}]
    res = optimize.minimize(lambda v: v @ q @ v - 2 * lin @ v, np.linalg.solve(q, lin),
                            jac=lambda v: 2 * (q @ v - lin), constraints=cons, method="SLSQP",
                            options={"maxiter": 500, "ftol": 1e-13})
    assert res.success, res.message
    cost = lambda h: h[:half] @ q @ h[:half] - 2 * lin @ h[:half]  # noqa: E731
    return np.concatenate([res.x, res.x[-1 - n % 2 :: -1]]), res.fun, cost


@pytest.mark.parametrize("order, cutoff_hz, dp, ds", [(75, 7.5, 0.01, 0.01), (76, 7.5, 0.01, 0.01), (60, 150.0, 0.02, 0.008)])
def test_agrees_with_an_independent_qp(order, cutoff_hz, dp, ds):
    d = design_cls_lowpass(order, cutoff_hz, FS, dp, ds)
    ref, ref_cost, cost = qp_reference(d)
    assert np.max(np.abs(ref - d.taps)) < 1e-6 * np.max(np.abs(d.taps))
    assert abs(cost(d.taps) - ref_cost) < 1e-10


@pytest.mark.parametrize("order, ds", [(75, 1e-10), (10, 1e-10)])
def test_impossible_bounds_raise_one_clear_line(order, ds):
    with pytest.raises(DesignError) as err:
        design_cls_lowpass(order, 7.5, FS, 0.01, ds)
    msg = str(err.value)
    assert "\n" not in msg and f"ds={ds:g}" in msg and "loosen" in msg


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"order": 1}, "order"),
        ({"order": 7.5}, "order"),
        ({"cutoff_hz": 500.0}, "Nyquist"),
        ({"dp": 0.0}, "dp and ds"),
        ({"ds": float("nan")}, "finite"),
        ({"dp": 0.6, "ds": 0.5}, "overlap"),
    ],
)
def test_malformed_specifications_are_config_errors(kw, match):
    with pytest.raises(ConfigError, match=match):
        design_cls_lowpass(**kw)


# ----------------------------------------------------------------------------- streaming


def test_streaming_zero_state_equals_lfilter(default_design, rng):
    taps = default_design.taps
    x = rng.normal(size=(1500, 6)) * [10, 10, 30, 1, 1, 1]
    ref = signal.lfilter(taps, 1.0, x, axis=0)
    f = StreamingFIR(taps, 6, prime="zero")
    out = np.empty(6)
    y = np.array([f.step(s, out=out).copy() for s in x])
    assert np.max(np.abs(y - ref)) < 1e-12
    g = StreamingFIR(taps, 6, prime="zero")
    blocks = np.concatenate([g.filter(x[:40]), g.filter(x[40:41]), g.filter(x[41:900]), [g.step(x[900])], g.filter(x[901:])])
    assert np.max(np.abs(blocks - ref)) < 1e-12


def test_streaming_first_primes_with_the_first_sample(default_design, rng):
    taps = default_design.taps
    x = rng.normal(size=(400, 12)) + 5.0
    zi = signal.lfilter_zi(taps, 1.0)[:, None] * x[0]
    ref, _ = signal.lfilter(taps, 1.0, x, axis=0, zi=zi)
    f = StreamingFIR(taps, 12, prime="first")
    y = np.array([f.step(s) for s in x])
    assert np.max(np.abs(y - ref)) < 1e-12
    # a constant input gives DC gain times the input from the first output on
    c = StreamingFIR(taps, 12, prime="first")
    y0 = np.array([c.step(x[0]) for _ in range(5)])
    assert np.allclose(y0, np.sum(taps) * x[0], rtol=0, atol=1e-12)
    c.reset()
    assert np.allclose(c.step(x[3]), np.sum(taps) * x[3], rtol=0, atol=1e-12)


def test_step_writes_into_out_and_rejects_bad_samples(default_design, rng):
    taps = default_design.taps
    x = rng.normal(size=(200, 6))
    ref = signal.lfilter(taps, 1.0, x, axis=0)
    f = StreamingFIR(taps, 6)
    out = np.empty(6)
    for k, s in enumerate(x):
        assert f.step(s, out=out) is out
        if k == 100:  # a NaN and a wrong shape are refused and leave the state as it was
            with pytest.raises(DataError, match="NaN"):
                f.step(np.full(6, np.nan))
            with pytest.raises(DataError, match=r"\(6,\)"):
                f.step(np.zeros(3))
    assert np.max(np.abs(out - ref[-1])) < 1e-12
    with pytest.raises(DataError):
        f.filter(np.zeros((5, 5)))
    with pytest.raises(ConfigError):
        StreamingFIR(taps, 6, prime="last")
    with pytest.raises(ConfigError):
        StreamingFIR([1.0, np.inf], 6)


def test_filter_config_round_trip_and_validation():
    cfg = FilterConfig(order=40, cutoff_hz=10.0, prime="zero")
    assert FilterConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    fir = cfg.streaming(6)
    assert fir.prime == "zero" and fir.taps.size == 41
    with pytest.raises(ConfigError, match="prime"):
        FilterConfig(prime="both")
    with pytest.raises(ConfigError, match="unknown"):
        FilterConfig.from_dict({"order": 75, "cutof_hz": 7.5})
    with pytest.raises(ConfigError, match="Nyquist"):
        FilterConfig(cutoff_hz=0.0)
    with pytest.raises(ConfigError, match="integer"):
        FilterConfig.from_dict({"order": 75.5})
    # the design is immutable, so configs share one cached design
    assert FilterConfig().design() is FilterConfig().design()
    with pytest.raises(ValueError):
        FilterConfig().design().taps[0] = 1.0


# ----------------------------------------------------------------------------- fundamental


def tap_test(rng, f0, fs=FS, seconds=12.0):
    """A container tap: damped sinusoid on every channel (different gains) plus noise,
    on top of a static load, sampled at fs."""
    t = np.arange(int(seconds * fs)) / fs
    ring = np.exp(-t / 1.2) * np.sin(2 * np.pi * f0 * t + 0.3)
    gains = np.array([2.0, 1.0, 4.0, 0.05, 0.08, 0.01])
    static = np.array([0.3, -0.2, -14.7, 0.02, 0.01, 0.0])
    noise = rng.normal(size=(t.size, 6)) * gains * 0.05
    return static + np.outer(ring, gains) + noise


@pytest.mark.parametrize("f0", [7.5, 4.3, 12.7])
def test_fundamental_of_a_damped_sinusoid_is_recovered(rng, f0):
    w = tap_test(rng, f0)
    est = estimate_fundamental(w, FS)
    assert abs(est["frequency_hz"] - f0) < 0.25
    assert est["proposed_cutoff_hz"] == est["frequency_hz"]
    assert abs(est["channels"][2]["frequency_hz"] - f0) < 0.25
    assert est["psd"].shape == (est["psd_freq_hz"].size, 6)
    one = estimate_fundamental(w[:, 2], FS, fmin_hz=2.0, fmax_hz=40.0)
    assert abs(one["frequency_hz"] - f0) < 0.25


def test_fundamental_refuses_unusable_signals(rng):
    w = tap_test(rng, 7.5)
    w[100, 3] = np.nan
    with pytest.raises(DataError, match="NaN"):
        estimate_fundamental(w, FS)
    with pytest.raises(DataError, match="flat"):
        estimate_fundamental(np.ones((5000, 6)), FS)
    with pytest.raises(DataError, match="64"):
        estimate_fundamental(np.ones((10, 6)), FS)
    with pytest.raises(ConfigError):
        estimate_fundamental(np.ones((5000, 6)), FS, fmin_hz=50, fmax_hz=20)


# ----------------------------------------------------------------------------- CLI


def test_filter_command_prints_the_default_design_as_json(capsys, default_design):
    assert cli.main(["filter", "--json", "--at", "2,7.5,30"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert np.array_equal(out["taps"], default_design.taps)
    assert out["order"] == 75 and out["group_delay_ms"] == 37.5
    assert out["max_passband_deviation"] <= 0.01 * (1 + 1e-5) and out["max_stopband_deviation"] <= 0.01 * (1 + 1e-5)
    assert out["passband_edge_hz"] <= 7.5 <= out["stopband_edge_hz"]
    att = amplitude(default_design.taps, np.array([2.0, 7.5, 30.0]))
    assert np.allclose(list(out["attenuation_db"].values()), 20 * np.log10(np.abs(att)), atol=1e-9)


def test_filter_command_errors_and_plot(capsys, tmp_path):
    assert cli.main(["filter", "--order", "10", "--ds", "1e-10"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "ds=1e-10" in err
    png = tmp_path / "response.png"
    assert cli.main(["filter", "--plot", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "-3 dB" in capsys.readouterr().out


def test_cutoff_command_reads_npy_and_csv(capsys, tmp_path, rng):
    w = tap_test(rng, 6.2, seconds=8.0)
    np.save(tmp_path / "tap.npy", w)
    np.savetxt(tmp_path / "tap.csv", w, delimiter=",", header="Fx,Fy,Fz,Tx,Ty,Tz", comments="")
    for name in ("tap.npy", "tap.csv"):
        assert cli.main(["cutoff", str(tmp_path / name), "--fs", "1000", "--json"]) == 0
        out = json.loads(capsys.readouterr().out)
        assert abs(out["frequency_hz"] - 6.2) < 0.25 and out["samples"] == w.shape[0]
    (tmp_path / "bad.npy").write_bytes(b"not an npy file")
    assert cli.main(["cutoff", str(tmp_path / "bad.npy")]) != 0
    err = capsys.readouterr().err.strip()
    assert err.startswith("forcelfd cutoff: error: cannot read") and "\n" not in err
    assert cli.main(["cutoff", str(tmp_path / "missing.csv")]) != 0
    assert "no such file" in capsys.readouterr().err


def _tap_session(path, w, period_ns, demo_from):
    """A session whose ``wrench_raw`` is ``w`` (T, 6), one record per cycle of ``period_ns``,
    demonstration 0 from record ``demo_from`` on."""
    from forcelfd.session import SessionWriter, new_record

    recs = new_record(len(w))
    recs["t_ns"] = np.arange(len(w)) * period_ns
    recs["wrench_raw"] = w
    recs["wrench_ext"] = 0.0
    recs["demo"] = -1
    recs["demo"][demo_from:] = 0
    with SessionWriter(path, {"task": {"name": "toy"}, "clock": {"period_ns": period_ns}}, block=True) as s:
        for i, r in enumerate(recs):
            if i == demo_from:
                s.event("demo_start", t_ns=int(r["t_ns"]), demo=0, task="toy")
            s.put(r)
        s.event("demo_end", t_ns=int(recs["t_ns"][-1]), demo=0, success=True)
    return path


def test_cutoff_command_reads_a_session_at_its_own_rate(capsys, tmp_path, rng):
    """A session's wrench_raw at its recorded period: the same estimate as the same samples in
    a .npy at that rate; a 2 ms session found at 500 Hz (the rate read from the session); one
    demonstration alone; a contradicting --fs-hz refused."""
    w = tap_test(rng, 6.2, seconds=8.0)
    np.save(tmp_path / "tap.npy", w)
    _tap_session(tmp_path / "tap.mcap", w, 1_000_000, demo_from=2000)
    assert cli.main(["cutoff", str(tmp_path / "tap.npy"), "--json"]) == 0
    from_npy = json.loads(capsys.readouterr().out)
    assert cli.main(["cutoff", str(tmp_path / "tap.mcap"), "--json"]) == 0
    from_session = json.loads(capsys.readouterr().out)
    assert from_session["frequency_hz"] == from_npy["frequency_hz"] and from_session["samples"] == len(w)
    assert from_session["fs_hz"] == 1000.0 and from_session["signal"] == "wrench_raw"
    assert cli.main(["cutoff", str(tmp_path / "tap.mcap"), "--demo", "0", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["samples"] == len(w) - 2000
    _tap_session(tmp_path / "tap500.mcap", tap_test(rng, 6.2, fs=500.0, seconds=8.0), 2_000_000, demo_from=0)
    assert cli.main(["cutoff", str(tmp_path / "tap500.mcap"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["fs_hz"] == 500.0 and abs(out["frequency_hz"] - 6.2) < 0.25
    assert cli.main(["cutoff", str(tmp_path / "tap500.mcap")]) == 0  # the printed summary, its rate the session's
    assert "channels at 500 Hz" in capsys.readouterr().out
    assert cli.main(["cutoff", str(tmp_path / "tap.npy")]) == 0
    assert "channels at 1000 Hz" in capsys.readouterr().out
    assert cli.main(["cutoff", str(tmp_path / "tap.mcap"), "--fs-hz", "500"]) == 2
    assert "recorded at 1000 Hz, not 500" in capsys.readouterr().err
    assert cli.main(["cutoff", str(tmp_path / "tap.npy"), "--demo", "0"]) == 2
    assert "--demo picks a session's demonstration" in capsys.readouterr().err
    (tmp_path / "tap.txt").write_text("1,2,3\n")
    assert cli.main(["cutoff", str(tmp_path / "tap.txt")]) != 0
    err = capsys.readouterr().err.strip()
    assert err.count("cannot read") == 1 and "\n" not in err
