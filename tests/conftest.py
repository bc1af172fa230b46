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
