"""MIFS-U on synthetic data whose structure is known."""

import numpy as np
import pytest

from forcelfd.errors import ConfigError, DataError
from forcelfd.mifs import MIFSConfig, select_inputs

T = 10_000


def _redundant_set(rng, copy_noise=0.3):
    """relevant: s1 + noise; redundant: another noisy copy of s1; weak: s2 (outputs depend on it
    a little); irrelevant: noise. Three outputs, mostly driven by s1."""
    s1, s2 = rng.standard_normal(T), rng.standard_normal(T)
    n = lambda: rng.standard_normal(T)  # noqa: E731
    X = np.column_stack([s1 + 0.3 * n(), s1 + copy_noise * n(), s2 + 0.3 * n(), n()])
    Y = np.column_stack([np.tanh(s1) + 0.25 * s2 + 0.3 * n(), s1 + 0.2 * s2 + 0.3 * n(),
                         s1 - 0.1 * s2 + 0.3 * n()])
    return X, Y, ["relevant", "redundant", "weak", "irrelevant"]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_irrelevant_inputs_are_never_chosen_before_relevant_ones(seed):
    rng = np.random.default_rng(seed)
    a, b, c = rng.standard_normal((3, T))
    noise = rng.standard_normal((3, T))
    # three independent relevant inputs of decreasing strength, one only non-linearly related
    X = np.column_stack([a, noise[0], b, noise[1], c, noise[2]])
    Y = np.column_stack([a + 0.5 * b**2 + 0.2 * c + 0.3 * rng.standard_normal(T),
                         -a + 0.3 * c + 0.3 * rng.standard_normal(T)])
    assert abs(np.corrcoef(b, Y[:, 0])[0, 1]) < 0.05  # b is invisible to correlation
    res = select_inputs(X, Y, MIFSConfig(k=6))
    assert sorted(res.selected[:3]) == [0, 2, 4]
    assert res.selected[0] == 0
    # the irrelevant ones carry at most the plug-in bias
    assert res.relevance[[1, 3, 5]].max() < 0.02 < res.relevance[[0, 2, 4]].min()


def test_redundant_input_is_preferred_over_a_weakly_relevant_one(rng):
    """Paper section 3.2: MIFS-U keeps choosing a redundant input (like T_x and F_z in pouring)
    because eq. 5 scales the redundancy I(x_s; x_i) by I(Y; x_s) / H(x_s) < 1, so a copy keeps
    a large part of its relevance. Even phi = 0.3 takes it and then stops (the paper's {T_x, F_z})."""
    X, Y, names = _redundant_set(rng)
    res = select_inputs(X, Y, MIFSConfig(k=4), names)
    assert res.selected_names == ["relevant", "redundant", "weak", "irrelevant"]
    step1 = res.steps[1].cond_mi
    assert step1[1] > 5 * step1[2]           # the copy still looks far better than the weak input
    assert step1[1] < 0.8 * res.relevance[1]  # ... although eq. 5 did penalise it
    auto = select_inputs(X, Y, MIFSConfig(phi=0.3), names)
    assert auto.selected_names == ["relevant", "redundant"]
    assert auto.zeta[0] >= 0.3 > auto.zeta[1]


def test_exact_copy_has_zero_conditional_mi(rng):
    X, Y, _ = _redundant_set(rng)
    X = np.column_stack([X, X[:, 0]])  # column 4 duplicates column 0
    res = select_inputs(X, Y, MIFSConfig(k=2))
    assert res.selected[0] in (0, 4)
    other = 4 if res.selected[0] == 0 else 0
    # I(Y; x | x) = I(Y; x) - I(Y; x) / H(x) * H(x) = 0
    assert res.steps[1].cond_mi[other] == pytest.approx(0.0, abs=1e-12)


def test_zeta_follows_eq6_and_phi_stops(rng):
    X, Y, _ = _redundant_set(rng)
    res = select_inputs(X, Y, MIFSConfig(phi=0.01))
    accumulated = res.relevance[res.selected[0]]
    for step in res.steps[1:]:
        assert step.zeta == pytest.approx(step.cond_mi[step.candidate] / accumulated, rel=1e-12)
        assert step.taken == (step.zeta >= 0.01)
        if step.taken:
            accumulated += step.cond_mi[step.candidate]
    assert res.selected_names == ["x0", "x1", "x2"]
    assert res.stop_reason.startswith("zeta")
    capped = select_inputs(X, Y, MIFSConfig(k=2, phi=0.01))
    assert capped.selected == res.selected[:2] and capped.stop_reason == "k reached"


def test_conditioning_on_all_selected_vs_only_the_last():
    """With a near-exact copy of the first choice, conditioning on all selected inputs (Kwak &
    Choi) keeps penalising the copy at step 2; the literal 'last x_s' reading forgets it."""
    rng = np.random.default_rng(7)
    s1, s2, s3 = rng.standard_normal((3, T))
    n = lambda: rng.standard_normal(T)  # noqa: E731
    X = np.column_stack([s1, s1 + 0.001 * n(), s2, s3])
    Y = np.column_stack([s1 + 0.8 * s2 + 0.5 * s3 + 0.3 * n(), s1 + 0.8 * s2 + 0.5 * s3 + 0.3 * n()])
    all_ = select_inputs(X, Y, MIFSConfig(k=3, conditioning="all"))
    last = select_inputs(X, Y, MIFSConfig(k=3, conditioning="last"))
    assert all_.selected[:2] == last.selected[:2] == [0, 2]
    assert all_.selected[2] == 3
    assert last.selected[2] == 1


def test_constant_input_is_harmless(rng):
    X, Y, _ = _redundant_set(rng)
    X = np.column_stack([np.zeros(T), X])
    res = select_inputs(X, Y, MIFSConfig(k=5))
    assert res.relevance[0] == 0.0 and res.entropy[0] == 0.0
    assert res.selected[-1] == 0
    assert np.all(np.isfinite([s.cond_mi[s.candidate] for s in res.steps]))


def test_nothing_informative_stops_the_phi_rule(rng):
    X = np.column_stack([np.zeros(T), np.ones(T)])
    res = select_inputs(X, rng.standard_normal((T, 2)), MIFSConfig(phi=0.3))
    assert res.selected == [0] and res.zeta == [0.0] and res.stop_reason.startswith("zeta")
    assert res.to_dict()["zeta"] == [0.0]  # JSON-safe


@pytest.mark.parametrize("kwargs, msg", [
    ({}, "k .* or phi"), ({"k": 0}, "positive"), ({"phi": 0.0}, r"\(0, 1\]"), ({"phi": 1.5}, r"\(0, 1\]"),
    ({"k": 2, "conditioning": "some"}, "conditioning"), ({"k": 2, "strategy": "x"}, "strategy"),
    ({"k": 2, "beta": -1.0}, "beta"),
])
def test_config_is_validated(kwargs, msg):
    with pytest.raises(ConfigError, match=msg):
        MIFSConfig(**kwargs)


def test_bad_data_is_rejected(rng):
    X, Y, names = _redundant_set(rng)
    with pytest.raises(DataError, match="same number of rows"):
        select_inputs(X[:-1], Y, MIFSConfig(k=2))
    with pytest.raises(DataError, match="names"):
        select_inputs(X, Y, MIFSConfig(k=2), names[:2])
    X[5, 1] = np.nan
    with pytest.raises(DataError, match="NaN"):
        select_inputs(X, Y, MIFSConfig(k=2))
