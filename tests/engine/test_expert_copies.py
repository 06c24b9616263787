"""How many times each expert episode is written (``--min-expert-frame-share``)."""

import pytest

from lerobot_sbr.engine.expert_copies import expert_copies
from lerobot_sbr.errors import ParameterError


def _share(copies: int, experts: int, other: int) -> float:
    return copies * experts / (copies * experts + other)


@pytest.mark.parametrize("share", [0.1, 0.3, 0.5, 0.75, 0.9])
@pytest.mark.parametrize(("experts", "other"), [(634, 4024), (100, 100), (7, 1000), (50, 1), (1, 0)])
def test_the_copies_are_the_fewest_that_reach_the_share(share, experts, other):
    k = expert_copies(experts, other, share)
    assert k >= 1 and _share(k, experts, other) >= share
    assert k == 1 or _share(k - 1, experts, other) < share


def test_known_counts():
    assert expert_copies(634, 4024, 0.5) == 7  # 4438 expert frames beside 4024: 52 %
    assert expert_copies(100, 300, 0.5) == 3  # exactly half
    assert expert_copies(100, 50, 0.5) == 1  # one copy is already two thirds


def test_share_zero_or_no_expert_frames_writes_one_copy():
    assert expert_copies(10, 10_000, 0.0) == 1
    assert expert_copies(0, 10_000, 0.5) == 1


@pytest.mark.parametrize("share", [-0.1, 1.0, 1.5])
def test_a_share_outside_zero_one_is_refused(share):
    with pytest.raises(ParameterError, match=r"\[0, 1\)") as info:
        expert_copies(10, 10, share)
    assert info.value.parameter == "min_expert_frame_share"


def test_negative_frame_counts_are_refused():
    with pytest.raises(ParameterError, match="frame counts"):
        expert_copies(-1, 10, 0.5)
