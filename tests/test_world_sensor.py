"""The sensor model: gauges through the calibration, noise, drift, quantisation, saturation."""

import numpy as np
import pytest

from forcelfd.errors import ConfigError, DataError
from forcelfd.ftcal import FTCalibration
from forcelfd.tasks.sensor_model import SensorModel, SensorModelConfig

QUIET = dict(noise_std=(0.0,) * 6, drift_per_s=(0.0,) * 6)
WRENCH = np.array([3.0, -2.0, 7.5, 0.12, -0.09, 0.05])


def test_gauges_are_int16_and_read_back_within_one_count():
    cal = FTCalibration()
    model = SensorModel(cal, SensorModelConfig(**QUIET))
    g = model.gauges(WRENCH, 0)
    assert g.dtype == np.int16 and g.shape == (6,)
    # rounding moves each gauge by <= 0.5 count: the wrench error is bounded by 0.5 |C| row sums
    bound = 0.5 * np.abs(cal.matrix).sum(axis=1) / np.array([cal.counts_per_force] * 3 + [cal.counts_per_torque] * 3)
    err = np.abs(model.wrench(g) - WRENCH)
    assert np.all(err <= bound + 1e-12)
    assert model.saturated is False


def test_bias_is_what_the_host_tare_removes():
    cal = FTCalibration()
    model = SensorModel(cal, SensorModelConfig(**QUIET))
    g = model.gauges(np.zeros(6), 0)
    assert np.array_equal(g.astype(int), np.array(model.config.bias_gauges))
    assert np.allclose(cal.gauges_to_wrench(g, model.bias_gauges), 0.0, atol=1e-12)


def test_noise_has_the_configured_std_and_zero_mean():
    std = np.array([0.05, 0.04, 0.08, 0.002, 0.003, 0.0015])
    model = SensorModel(config=SensorModelConfig(noise_std=tuple(std), drift_per_s=(0.0,) * 6, seed=4))
    n = 20000
    W = np.array([model.wrench(model.gauges(WRENCH, 0)) for _ in range(n)])
    # quantisation adds ~ count/sqrt(12) per axis (a few mN, 0.1 mN m): small against these stds
    assert np.allclose(W.std(axis=0), std, rtol=0.05)
    assert np.all(np.abs(W.mean(axis=0) - WRENCH) < 4 * std / np.sqrt(n) + 2e-4)


def test_drift_is_linear_in_time():
    drift = np.array([0.01, -0.02, 0.005, 1e-4, -2e-4, 3e-4])
    model = SensorModel(config=SensorModelConfig(noise_std=(0.0,) * 6, drift_per_s=tuple(drift)))
    t_s = 100.0
    w = model.wrench(model.gauges(WRENCH, int(t_s * 1e9)))
    assert np.allclose(w - WRENCH, drift * t_s, atol=0.02)  # 1 N of drift, read within a few counts


def test_saturation_clips_at_the_stated_range_and_sets_the_flag():
    cal = FTCalibration()
    model = SensorModel(cal, SensorModelConfig(**QUIET))
    over = WRENCH.copy()
    over[2] = 500.0  # Fz range 240 N
    w = model.wrench(model.gauges(over, 0))
    assert model.saturated is True
    assert w[2] == pytest.approx(cal.range_wrench[2], abs=0.05)
    model.gauges(WRENCH, 0)
    assert model.saturated is False
    tight = SensorModel(cal, SensorModelConfig(**QUIET, saturation_wrench=(10, 10, 10, 0.1, 0.1, 0.1)))
    w = tight.wrench(tight.gauges(WRENCH, 0))
    assert tight.saturated and w[3] == pytest.approx(0.1, abs=1e-3)


def test_same_seed_same_gauges_and_reset_restarts_the_stream():
    a = SensorModel(config=SensorModelConfig(seed=9))
    b = SensorModel(config=SensorModelConfig(seed=9))
    ga = [a.gauges(WRENCH, k * 1_000_000) for k in range(50)]
    gb = [b.gauges(WRENCH, k * 1_000_000) for k in range(50)]
    assert np.array_equal(np.array(ga), np.array(gb))
    a.reset()
    assert np.array_equal(a.gauges(WRENCH, 0), ga[0])
    c = SensorModel(config=SensorModelConfig(seed=10))
    assert not np.array_equal(c.gauges(WRENCH, 0), ga[0])


def test_bad_input_and_config_are_refused():
    model = SensorModel()
    with pytest.raises(DataError, match="finite"):
        model.gauges(np.array([np.nan, 0, 0, 0, 0, 0]), 0)
    with pytest.raises(DataError):
        model.gauges(np.zeros(5), 0)
    with pytest.raises(ConfigError, match="noise_std"):
        SensorModelConfig(noise_std=(-1.0,) * 6)
    with pytest.raises(ConfigError, match="bias_gauges"):
        SensorModelConfig(bias_gauges=(40000,) * 6)
    with pytest.raises(ConfigError, match="saturation_wrench"):
        SensorModelConfig(saturation_wrench=(0.0,) * 6)


def test_gauges_follow_the_documented_formula_reading_by_reading():
    """Against the module docstring's formula written out per reading (its own normal draw
    per reading, numpy's clip and rint): the block-drawn noise is the same stream, so every
    gauge agrees to within one count (summation order may move a .5 across), across a
    noise block boundary, with drift and saturation in play."""
    cal = FTCalibration()
    cfg = SensorModelConfig(seed=3, saturation_wrench=(20, 20, 20, 0.5, 0.5, 0.5))
    model = SensorModel(cal, cfg)
    rng = np.random.default_rng(3)
    A = cal.wrench_to_gauges(np.eye(6)).T
    std, drift, bias, r = (np.asarray(v, float) for v in (cfg.noise_std, cfg.drift_per_s, cfg.bias_gauges,
                                                          cfg.saturation_wrench))
    waves = np.random.default_rng(8).uniform(-1, 1, size=(2500, 6)) * np.array([30, 30, 30, 0.7, 0.7, 0.7])
    worst, flags = 0, []
    for k, w in enumerate(waves):
        t_ns = k * 1_000_000
        g = model.gauges(w, t_ns)
        ref = np.rint(A @ np.clip(w, -r, r) + A @ (std * rng.standard_normal(6)) + A @ drift * (t_ns * 1e-9) + bias)
        worst = max(worst, int(np.abs(g.astype(int) - np.clip(ref, -32768, 32767)).max()))
        flags.append(model.saturated == bool(np.any(np.abs(w) > r) or ref.min() < -32768 or ref.max() > 32767))
    assert worst <= 1
    assert all(flags) and 0 < sum(np.any(np.abs(waves) > r, axis=1)) < len(waves)
