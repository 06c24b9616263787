"""Tests of grouping retrieved frames into padded segments (method.md, "Output")."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lerobot_sbr.constants import CONTEXT_STEP, EXPERT_STEP, NOT_RETRIEVED
from lerobot_sbr.engine.segments import group_segments, segment_frame_labels

C = CONTEXT_STEP


def one_episode(length, retrieved, episode=0):
    """Inputs of ``group_segments`` for one episode of ``length`` frames, ``retrieved`` = {frame: step}."""
    step = np.full(length, NOT_RETRIEVED)
    for frame, s in retrieved.items():
        step[frame] = s
    return step, {episode: length}, np.full(length, episode), np.arange(length)


def spans(segments):
    return [(s.source_episode, s.start, s.first_retrieved, s.last_retrieved, s.end) for s in segments]


def test_step_constants_are_distinct():
    assert len({NOT_RETRIEVED, CONTEXT_STEP}) == 2
    assert CONTEXT_STEP < 0 and EXPERT_STEP < 0 and CONTEXT_STEP != EXPERT_STEP


def test_close_runs_merge_with_holes_at_weight_zero():
    # Retrieved 10, 11 and 14, 15 with 1 context frame before and 2 after: 14 - 11 = 3 <= 1 + 2 + 1, the
    # padded spans [9, 13] and [13, 17] overlap, so there is one segment from 9 to 17 with holes at 12, 13.
    retrieved = {10: 2, 11: 1, 14: 0, 15: 3}
    segments = group_segments(*one_episode(30, retrieved), context_before=1, context_after=2)
    assert spans(segments) == [(0, 9, 10, 15, 17)]
    seg = segments[0]
    assert seg.num_retrieved == 4
    assert seg.steps == (0, 1, 2, 3)
    assert seg.length == 9
    gamma = 0.7
    source, steps, weights = segment_frame_labels(seg, retrieved, gamma)
    assert source.tolist() == list(range(9, 18))
    assert steps.tolist() == [C, 2, 1, C, C, 0, 3, C, C]
    np.testing.assert_allclose(weights, [0, gamma**2, gamma, 0, 0, 1, gamma**3, 0, 0], rtol=1e-6)
    assert weights.dtype == np.float32
    assert seg.to_dict()["steps"] == [0, 1, 2, 3]


@pytest.mark.parametrize(
    ("retrieved", "expected"),
    [
        # 8 - 4 = 4 = 1 + 2 + 1: the padded spans [3, 6] and [7, 10] touch, one segment.
        ({3: 0, 4: 0, 8: 1}, [(0, 2, 3, 8, 10)]),
        # 9 - 4 = 5: the padded spans [3, 6] and [8, 11] leave frame 7 out, two segments.
        ({3: 0, 4: 0, 9: 1}, [(0, 2, 3, 4, 6), (0, 8, 9, 9, 11)]),
    ],
)
def test_far_runs_give_separate_segments(retrieved, expected):
    segments = group_segments(*one_episode(20, retrieved), context_before=1, context_after=2)
    assert spans(segments) == expected


def test_separate_segments_carry_their_own_steps_and_counts():
    retrieved = {2: 0, 3: 1, 12: 4}
    first, second = group_segments(*one_episode(20, retrieved), context_before=0, context_after=0)
    assert (first.num_retrieved, first.steps) == (2, (0, 1))
    assert (second.num_retrieved, second.steps) == (1, (4,))
    assert (second.start, second.end, second.length) == (12, 12, 1)


def test_padding_is_clipped_at_the_episode_bounds():
    retrieved = {0: 0, 1: 1, 18: 2, 19: 3}
    segments = group_segments(*one_episode(20, retrieved), context_before=3, context_after=4)
    assert spans(segments) == [(0, 0, 0, 1, 5), (0, 15, 18, 19, 19)]
    source, steps, weights = segment_frame_labels(segments[1], retrieved, 0.5)
    assert source.tolist() == [15, 16, 17, 18, 19]
    assert steps.tolist() == [C, C, C, 2, 3]
    np.testing.assert_allclose(weights, [0, 0, 0, 0.25, 0.125])


def test_zero_context_merges_only_adjacent_frames():
    retrieved = {4: 0, 5: 0, 7: 1}
    segments = group_segments(*one_episode(10, retrieved), context_before=0, context_after=0)
    assert spans(segments) == [(0, 4, 4, 5, 5), (0, 7, 7, 7, 7)]


def test_segments_stay_within_their_episode_and_are_ordered():
    # Rows of episode 5 (length 6) come before episode 2 (length 8), and frame indices are shuffled within
    # each; episode 9 has no retrieved frame.
    rows = [(5, 3, 0), (5, 0, -1), (5, 5, 1), (2, 7, 2), (2, 0, 0), (2, 1, -1), (9, 0, -1), (5, 4, -1)]
    ep = np.array([r[0] for r in rows])
    frames = np.array([r[1] for r in rows])
    step = np.array([r[2] for r in rows])
    lengths = {5: 6, 2: 8, 9: 3}
    segments = group_segments(step, lengths, ep, frames, context_before=2, context_after=2)
    assert spans(segments) == [(2, 0, 0, 0, 2), (2, 5, 7, 7, 7), (5, 1, 3, 5, 5)]
    assert segments[2].steps == (0, 1)
    assert segments[2].num_retrieved == 2


def test_nothing_retrieved_gives_no_segment_and_negative_context_raises():
    assert group_segments(*one_episode(10, {}), context_before=2, context_after=2) == []
    with pytest.raises(ValueError):
        group_segments(*one_episode(10, {3: 0}), context_before=-1, context_after=2)
    with pytest.raises(ValueError):
        group_segments(*one_episode(10, {3: 0}), context_before=1, context_after=-2)


@settings(max_examples=80, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    lengths=st.lists(st.integers(1, 25), min_size=1, max_size=4),
    p=st.floats(0.0, 0.6),
    context_before=st.integers(0, 4),
    context_after=st.integers(0, 4),
    gamma=st.floats(0.1, 1.0),
)
def test_segment_properties(seed, lengths, p, context_before, context_after, gamma):
    rng = np.random.default_rng(seed)
    ep = np.concatenate([np.full(n, i) for i, n in enumerate(lengths)])
    frames = np.concatenate([np.arange(n) for n in lengths])
    step = np.where(rng.random(len(ep)) < p, rng.integers(0, 5, len(ep)), NOT_RETRIEVED)
    episode_lengths = dict(enumerate(lengths))
    segments = group_segments(step, episode_lengths, ep, frames, context_before, context_after)
    retrieved = {(int(e), int(f)): int(s) for e, f, s in zip(ep, frames, step, strict=True) if s >= 0}
    covered = {}
    for i, seg in enumerate(segments):
        e = seg.source_episode
        assert seg.start == max(0, seg.first_retrieved - context_before)
        assert seg.end == min(lengths[e] - 1, seg.last_retrieved + context_after)
        inside = {f: s for (ee, f), s in retrieved.items() if ee == e and seg.start <= f <= seg.end}
        assert min(inside) == seg.first_retrieved and max(inside) == seg.last_retrieved
        assert seg.num_retrieved == len(inside)
        assert seg.steps == tuple(sorted(set(inside.values())))
        # Holes inside a segment are shorter than the context; consecutive segments are farther apart.
        gaps = np.diff(sorted(inside))
        assert np.all(gaps <= context_before + context_after + 1)
        if i > 0 and segments[i - 1].source_episode == e:
            assert seg.first_retrieved - segments[i - 1].last_retrieved > context_before + context_after + 1
            assert seg.start > segments[i - 1].end
        elif i > 0:
            assert segments[i - 1].source_episode < e
        source, steps, weights = segment_frame_labels(seg, inside, gamma)
        assert source.tolist() == list(range(seg.start, seg.end + 1))
        for f, s, w in zip(source, steps, weights, strict=True):
            if int(f) in inside:
                assert s == inside[int(f)]
                assert w == pytest.approx(gamma ** inside[int(f)], rel=1e-6)
            else:
                assert s == CONTEXT_STEP and w == 0
            covered[(e, int(f))] = covered.get((e, int(f)), 0) + 1
    # Every retrieved frame is in exactly one segment, and no frame is written twice.
    assert all(covered.get(key) == 1 for key in retrieved)
    assert all(v == 1 for v in covered.values())


def test_retrieved_runs_drop_context_and_split_at_holes():
    from lerobot_sbr.engine.segments import retrieved_runs

    step = np.array([-1, 0, 1, -1, 2, -1, -1, -1, -1, 0])
    ep = np.zeros(10, int)
    frames = np.arange(10)
    segments = group_segments(step, {0: 10}, ep, frames, context_before=1, context_after=2)
    by_frame = {0: {int(f): int(s) for f, s in zip(frames, step, strict=True) if s >= 0}}
    runs = retrieved_runs(segments, by_frame)
    assert [(r.start, r.end, r.num_retrieved, r.steps) for r in runs] == [
        (1, 2, 2, (0, 1)),
        (4, 4, 1, (2,)),
        (9, 9, 1, (0,)),
    ]
    assert all(r.start == r.first_retrieved and r.end == r.last_retrieved for r in runs)
