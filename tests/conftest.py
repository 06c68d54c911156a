import numpy as np
import pytest

import agents  # noqa: F401  (registers the operators)
import safeshare_env  # noqa: F401  (registers the ids)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
