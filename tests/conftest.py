import os

import numpy as np
import pytest

# A run that does not name its workers runs in one process here (inherited by the scripts the
# tests start): a spawned worker imports the package, numba's cache and often torch again, which
# the suite would pay for every tiny run. The tests of the pool name their workers.
os.environ["SAFESHARE_WORKERS"] = "1"

import agents  # noqa: F401  (registers the operators)
import safeshare_env  # noqa: F401  (registers the ids)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
