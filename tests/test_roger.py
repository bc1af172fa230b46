"""ROGER (forcelfd.roger, forcelfd.multimap.RogerPredictor) on seed 000's square-root
multimap (its Fig. 7): y = +/- sqrt(x), each x seen on both branches."""

import numpy as np
import pytest
from sklearn.mixture import GaussianMixture

from forcelfd.errors import ConfigError, DataError, NotFittedError
from forcelfd.gmr import GMR
from forcelfd.multimap_cases import square_root
from forcelfd.roger import Roger, RogerConfig, branch_purity
from forcelfd.sogp import SOGP


def predictor(r, scale, context=5):
    return r.predictor(context=context, input_mean=[scale[0]], input_scale=[scale[1]],
                       output_mean=[scale[2]], output_scale=[scale[3]])


@pytest.fixture(scope="module")
def fitted():
    X, Y, s, scale = square_root(0)
    return Roger(RogerConfig(), seed=0).fit(X, Y), X, Y, s, scale


def test_roger_assigns_the_branches_where_gmr_averages_them(fitted):
    r, X, Y, s, scale = fitted
    # seed 000's configuration (P = 10, cap 333, alpha 0.5): each point's expert holds its branch
    assert branch_purity(r.assignments_, s) >= 0.95  # measured 0.9725
    # GMR of a 5-component mixture of the same data answers the branches' mean, about 0
    gm = GaussianMixture(5, covariance_type="full", random_state=0).fit(np.column_stack([X[:, 0], Y]))
    gmr = GMR(gm.weights_, gm.means_, gm.covariances_, [0], [1])
    x = np.linspace(1.0, 4.0, 31)
    y_gmr = gmr.predict(((x - scale[0]) / scale[1])[:, None])[:, 0] * scale[3] + scale[2]
    nearest = np.minimum(np.abs(y_gmr - np.sqrt(x)), np.abs(y_gmr + np.sqrt(x)))
    assert np.mean(nearest) > 0.8  # between the branches (|y| <= 0.52 measured; they are >= 1 away)
    # ROGER's large experts each follow one branch where their points are, both branches covered
    pred = predictor(r, scale)
    z = r.assignments_
    x_all = X[:, 0] * scale[1] + scale[0]
    signs = []
    for k, e in enumerate(r.experts()):
        own = x_all[(z == k) & (x_all >= 1.0)]
        if len(own) < 50:
            continue
        ys = np.array([pred.expert_outputs(np.array([v]))[k, 0] for v in own])
        sign = np.sign(np.median(ys))
        signs.append(sign)
        assert np.max(np.abs(ys - sign * np.sqrt(own))) < 0.2
    assert sorted(set(signs)) == [-1.0, 1.0]


def test_prediction_keeps_the_branch_of_the_recent_context(fitted):
    r, X, Y, s, scale = fitted
    pred = predictor(r, scale, context=5)
    x = np.linspace(0.5, 4.0, 40)
    for branch in (-1, 1):
        pred.reset()
        for v in x[:3]:  # three ticks on the branch, as applied by a teacher
            pred.step(np.array([v]))
            pred.observe(np.array([branch * np.sqrt(v)]))
        out = np.array([pred.step(np.array([v]))[0] for v in x[3:]])  # then on its own outputs
        assert np.max(np.abs(out - branch * np.sqrt(x[3:]))) < 0.15


def test_same_seed_same_assignments_and_experts_are_their_points_sogp():
    X, Y, s, _ = square_root(3, n=150)
    cfg = RogerConfig(n_particles=6)
    a = Roger(cfg, seed=5).fit(X, Y)
    b = Roger(cfg, seed=5).fit(X, Y)
    assert a.n_resampled_ > 0  # resampling (and copy on write) took place
    for p in range(cfg.n_particles):
        assert np.array_equal(a.particle_assignments(p), b.particle_assignments(p))
    # copy on write: every particle's expert k is exactly the SOGP of the points it assigned to k
    for p in range(cfg.n_particles):
        z = a.particle_assignments(p)
        for k, e in enumerate(a.experts(p)):
            ref = SOGP(cfg.sogp).partial_fit(X[z == k], Y[z == k])
            assert e["n"] == int(np.sum(z == k))
            np.testing.assert_allclose(e["alpha"], ref.alpha_, rtol=1e-10, atol=1e-12)
            np.testing.assert_allclose(e["gate_mean"], (0.1 * 0 + X[z == k].sum(0)) / (0.1 + e["n"]), rtol=1e-12)


def test_one_expert_when_the_prior_forbids_more():
    # a tiny CRP concentration: the new-expert term is negligible, one SOGP takes every point
    X, Y, _, _ = square_root(1, n=60)
    r = Roger(RogerConfig(alpha=1e-300, n_particles=2), seed=0).fit(X, Y)
    assert r.n_experts_ == 1 and np.all(r.assignments_ == 0)


def test_bad_input():
    with pytest.raises(ConfigError, match="n_particles"):
        RogerConfig(n_particles=0)
    with pytest.raises(ConfigError, match="alpha"):
        RogerConfig(alpha=-1.0)
    with pytest.raises(NotFittedError):
        Roger().assignments_
    with pytest.raises(DataError, match="same T"):
        Roger().fit(np.zeros((3, 1)), np.zeros(4))
    with pytest.raises(DataError, match="NaN"):
        Roger().fit(np.array([[np.nan]]), np.zeros(1))


def _reference_outputs(experts, x, ls, sf2, sn2):
    """Each expert's SOGP mean and predictive variance at x, one by one (the definitions)."""
    out = []
    for e in experts:
        d = (e["basis"] - x) / ls
        kv = sf2 * np.exp(-0.5 * np.sum(d * d, axis=1))
        var = min(max(sf2 + kv @ e["C"] @ kv, 0.0), sf2) + sn2
        out.append((kv @ e["alpha"], var))
    return out


@pytest.mark.parametrize("sizes", [(3, 7, 12), (1500, 1500)])  # padded blocks; past the padding budget, a loop
def test_predictor_evaluates_every_expert_as_defined(sizes):
    from forcelfd.multimap import RogerPredictor

    rng = np.random.default_rng(len(sizes))
    experts = []
    for n in sizes:
        M = rng.standard_normal((n, n)) / n
        experts.append({"n": n, "basis": rng.uniform(-2, 2, (n, 2)), "alpha": rng.standard_normal((n, 3)) / n,
                        "C": -(M @ M.T), "gate_mean": rng.standard_normal(2), "gate_scale": np.eye(2) * 0.5,
                        "gate_dof": 3.0})
    pred = RogerPredictor(experts, 0.7, 1.0, 0.1, 0.5)
    x = np.array([0.3, -0.4])
    got, variances = pred.expert_outputs(x, return_var=True)
    for k, (mean, var) in enumerate(_reference_outputs(experts, x, 0.7, 1.0, 0.1)):
        np.testing.assert_allclose(got[k], mean, rtol=1e-10, atol=1e-13)
        assert variances[k] == pytest.approx(var, rel=1e-10)
