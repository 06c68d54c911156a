import os

from evaluation.backend import THREAD_VARS  # (imports no numpy)

# One BLAS (and OpenMP) thread in the suite and in the scripts it starts, as in the evaluation's
# workers: the tests' arrays are small, and OpenBLAS's threads then spin more CPU than they save
# time (the campaigns' tests: a quarter of their CPU). Set before numpy is imported; a variable
# the user set is kept.
for _var in THREAD_VARS:
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

# A run that does not name its workers runs in one process here (inherited by the scripts the
# tests start): a spawned worker imports the package, numba's cache and often torch again, which
# the suite would pay for every tiny run. The tests of the pool name their workers.
os.environ["SAFESHARE_WORKERS"] = "1"

import agents  # noqa: F401  (registers the operators)
import safeshare_env  # noqa: F401  (registers the ids)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
