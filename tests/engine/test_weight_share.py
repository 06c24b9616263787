"""The cap on the retrieved frames' share of the total weight (``--max-retrieved-share``)."""

import numpy as np
import pytest

from lerobot_sbr.engine.weight_share import cap_retrieved_share, retrieved_share
from lerobot_sbr.errors import ParameterError


def test_weights_above_the_cap_shrink_to_it_by_one_factor():
    rng = np.random.default_rng(0)
    weight = np.where(rng.random(500) < 0.6, 0.9 ** rng.integers(0, 10, 500), 0.0).astype(np.float32)
    expert = 100.0
    assert retrieved_share(float(weight.sum()), expert) > 0.5
    capped, factor = cap_retrieved_share(weight, expert, 0.5)
    assert 0 < factor < 1
    np.testing.assert_allclose(capped.sum(dtype=np.float64), expert, rtol=1e-5)  # share 0.5: = experts
    np.testing.assert_allclose(capped, weight * factor, rtol=1e-6)
    assert (capped[weight == 0] == 0).all()
    np.testing.assert_allclose(retrieved_share(float(capped.sum(dtype=np.float64)), expert), 0.5, rtol=1e-5)


@pytest.mark.parametrize("share", [0.2, 0.8])
def test_the_capped_share_is_the_cap(share):
    weight = np.full(1000, 0.7, np.float32)
    capped, _ = cap_retrieved_share(weight, 50.0, share)
    np.testing.assert_allclose(retrieved_share(float(capped.sum(dtype=np.float64)), 50.0), share, rtol=1e-5)


def test_weights_within_the_cap_and_a_cap_of_one_change_nothing():
    weight = np.full(10, 0.5, np.float32)  # 5 against 100 expert frames: share 0.048
    for share in (0.3, 1.0):
        kept, factor = cap_retrieved_share(weight, 100.0, share)
        assert factor == 1.0
        np.testing.assert_array_equal(kept, weight)
    kept, factor = cap_retrieved_share(np.full(10, 50.0, np.float32), 1.0, 1.0)
    assert factor == 1.0 and kept.sum() == 500.0


def test_no_weight_at_all_is_share_zero():
    assert retrieved_share(0.0, 0.0) == 0.0
    kept, factor = cap_retrieved_share(np.zeros(4, np.float32), 10.0, 0.5)
    assert factor == 1.0 and not kept.any()


@pytest.mark.parametrize("share", [0.0, -0.1, 1.5])
def test_a_share_outside_zero_one_is_refused(share):
    with pytest.raises(ParameterError, match="max_retrieved_share") as info:
        cap_retrieved_share(np.ones(3, np.float32), 1.0, share)
    assert info.value.parameter == "max_retrieved_share"
