"""The trial runner on a local Ray runtime and a Dask LocalCluster: the same short replay
trials give identical results on loky, Ray and Dask (each trial seeded by its spec, never by
the worker).  Each runtime is started once for the module (Ray takes seconds to start).
Skipped when the ``ray`` / ``dask`` extras are not installed.  Budget: about 20 s quiet (Ray's
start-up 5 s of it), 30-40 s at load 5-7."""

import pytest

from forcelfd.app.replay import ControllerSpec, ReplayConfig, TrialSpec, identify_payload_file, run_trial
from forcelfd.errors import ConfigError
from forcelfd.parallel import run_parallel, trial_seed


@pytest.fixture(scope="module")
def specs(tmp_path_factory):
    """Three short trials (0.6 s of simulated time each) of the two baselines, sharing one
    identified payload file, two from the same random start with different controllers."""
    payload = str(identify_payload_file(tmp_path_factory.mktemp("payload") / "payload.json"))
    cfg = ReplayConfig(max_trial_s=0.6, payload=payload)
    return [TrialSpec(ControllerSpec("hand-coded"), 4, trial_seed(0, "b", 0), cfg, labels={"index": 0}),
            TrialSpec(ControllerSpec("hand-coded"), "random", trial_seed(0, "b", 1), cfg, labels={"index": 1}),
            TrialSpec(ControllerSpec("random"), "random", trial_seed(0, "b", 1), cfg, labels={"index": 2})]


@pytest.fixture(scope="module")
def reference(specs):
    """The loky runner's results, wall times removed."""
    return _strip(run_parallel(run_trial, specs, n_jobs=2, backend="loky", progress=False))


def _strip(results):
    for r in results:
        r.pop("wall_s")
    return results


@pytest.fixture(scope="module")
def ray_runtime():
    ray = pytest.importorskip("ray")
    import logging

    ray.init(num_cpus=2, include_dashboard=False, logging_level=logging.WARNING)
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def dask_cluster():
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as c:
        yield c


def test_reference_trials_are_real_and_distinct(reference):
    assert [r["index"] for r in reference] == [0, 1, 2]  # the items' order, not completion order
    assert all(r["outcome"] in ("success", "timeout", "stalled") for r in reference)
    assert all(0 < r["duration_s"] <= 0.6 + 1e-9 for r in reference)
    # the same seed draws the same random start for either controller (common random numbers)
    assert reference[1]["start_xy"] == reference[2]["start_xy"] != reference[0]["start_xy"]
    assert reference[1]["controller"] != reference[2]["controller"]


def test_ray_gives_loky_results(ray_runtime, specs, reference):
    """On the caller's Ray runtime (already initialised: used as it is, left running)."""
    assert _strip(run_parallel(run_trial, specs, n_jobs=2, backend="ray", progress=False)) == reference
    assert ray_runtime.is_initialized()


def test_dask_gives_loky_results_on_a_scheduler_address(dask_cluster, specs, reference):
    """On a running scheduler, by its address: the cluster path of ``--address``."""
    got = run_parallel(run_trial, specs, n_jobs=2, backend="dask", progress=False,
                       address=dask_cluster.scheduler_address)
    assert _strip(got) == reference
    assert len(dask_cluster.scheduler_info["workers"]) == 2  # the cluster is left running


def test_dask_without_an_address_starts_and_stops_its_own_cluster(specs, reference):
    pytest.importorskip("dask.distributed")
    assert _strip(run_parallel(run_trial, specs[:1], n_jobs=1, backend="dask", progress=False)) == reference[:1]


def test_worker_errors_reach_the_caller(ray_runtime, dask_cluster, specs):
    bad = [TrialSpec(ControllerSpec("hand-coded"), 99, 0, specs[0].config)]  # there is no start 99
    with pytest.raises(ConfigError):
        run_parallel(run_trial, bad, backend="ray", progress=False)
    with pytest.raises(ConfigError):
        run_parallel(run_trial, bad, backend="dask", progress=False, address=dask_cluster.scheduler_address)


def test_address_needs_a_cluster_backend():
    with pytest.raises(ConfigError, match="--backend ray or --backend dask"):
        run_parallel(run_trial, [None], backend="loky", address="tcp://127.0.0.1:8786")
    with pytest.raises(ConfigError, match="--backend must be one of"):
        run_parallel(run_trial, [None], backend="spark")


def test_an_unreachable_address_is_one_line_not_a_long_retry():
    import socket

    with socket.socket() as s:  # a port nobody listens on: bound, never listening
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        for backend, address in (("ray", f"127.0.0.1:{port}"), ("dask", f"tcp://127.0.0.1:{port}")):
            pytest.importorskip(backend)
            with pytest.raises(ConfigError, match="cannot reach the"):
                run_parallel(run_trial, [None], backend=backend, address=address)
