import numpy as np
import pytest


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


# Property tests draw their examples from a fixed seed, so a run is reproducible (the same
# examples in CI as on a developer's machine); set HYPOTHESIS_PROFILE=explore to search afresh.
import os

from hypothesis import settings

settings.register_profile("reproducible", derandomize=True, database=None)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "reproducible"))


@pytest.fixture(scope="session")
def teach_policy():
    """A folder with ``sessions/`` (five ball-in-box demonstrations from position 4, up to 6 s)
    and ``policy.json`` trained on them (2-3 states): the teaching and DAgger tests' policy,
    recorded and trained once per run."""
    import tempfile
    from pathlib import Path

    from forcelfd.app.experiments import record_training_set, train_policy
    from forcelfd.dataset import DatasetConfig, load_sessions
    from forcelfd.hmm import HMMConfig
    from forcelfd.learn import TrainSettings

    with tempfile.TemporaryDirectory(prefix="forcelfd-teach-") as tmp:
        folder = Path(tmp)
        files, _ = record_training_set(folder / "sessions", 5, seed=1, n_jobs=1, positions=[4], max_demo_s=6)
        train_policy(load_sessions(files, DatasetConfig(task="ball-in-box")),
                     TrainSettings(states=(2, 3), hmm=HMMConfig(n_jobs=1)), folder / "policy.json")
        yield folder
