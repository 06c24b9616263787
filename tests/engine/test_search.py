"""Tests of the backward search (method.md, "Backward search"): hand-derived and brute-force answers."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from lerobot_sbr.constants import NOT_RETRIEVED
from lerobot_sbr.engine.search import (
    SearchConfig,
    backward_search,
    nearest_distances,
    predecessor_valid,
)
from lerobot_sbr.errors import ParameterError, SBRError

MODES = ("literal", "trace")


def run(z_e, z_o, ep, mode, delta=0.95, k=3, gamma=0.9, **kwargs):
    config = SearchConfig(delta=delta, k=k, gamma=gamma, mode=mode, dtype="float64", **kwargs)
    return backward_search(np.asarray(z_e, float), np.asarray(z_o, float), np.asarray(ep), config)


def column(values):
    return np.asarray(values, dtype=float)[:, None]


# --------------------------------------------------------------------------------------------------
# Hand-built cases
# --------------------------------------------------------------------------------------------------

CHAIN = column(np.arange(10, 0, -1))  # one imperfect episode at 10, 9, ..., 1
CHAIN_EXPERT = column([0.0])


@pytest.mark.parametrize(
    ("mode", "expected_step", "expected_counts", "expected_reached"),
    [
        ("literal", [-1, -1, -1, -1, 2, -1, 1, -1, 0, -1], [1, 1, 1], [1, 2, 3]),
        ("trace", [-1, -1, -1, -1, 2, 2, 1, 1, 0, -1], [1, 2, 2], [1, 3, 5]),
    ],
)
def test_method_md_worked_example(mode, expected_step, expected_counts, expected_reached):
    gamma = 0.8
    result = run(CHAIN_EXPERT, CHAIN, np.zeros(10, int), mode, delta=0.95, k=3, gamma=gamma)
    assert result.step.tolist() == expected_step
    assert result.counts == expected_counts
    assert result.reached_counts == expected_reached
    assert result.d_min == pytest.approx(1.0)
    assert result.d_max == pytest.approx(10.0)
    assert result.radius == pytest.approx(1.45)
    # Only the frame at 1 is within r of the expert set itself.
    assert result.expert_like.tolist() == [False] * 9 + [True]
    expected_weight = [gamma**s if s >= 0 else 0.0 for s in expected_step]
    np.testing.assert_allclose(result.weight, expected_weight, rtol=1e-6)
    assert result.num_retrieved == sum(s >= 0 for s in expected_step)
    np.testing.assert_array_equal(result.retrieved, np.array(expected_step) >= 0)
    # F_0 = (d_max - d) / (d_max - d_min) with d the distance to 0.
    np.testing.assert_allclose(result.f_values[0], (10 - CHAIN[:, 0]) / 9, atol=1e-6)
    assert result.f_values.shape == (3, 10)


def test_worked_example_runs_until_the_episode_is_exhausted():
    # With a large K the trace mode retrieves every frame from 2 to 10 (two per step) and then stops.
    result = run(CHAIN_EXPERT, CHAIN, np.zeros(10, int), "trace", k=20)
    assert result.step.tolist() == [4, 4, 3, 3, 2, 2, 1, 1, 0, -1]
    assert result.counts == [1, 2, 2, 2, 2, 0]
    assert len(result.f_values) == len(result.counts)
    literal = run(CHAIN_EXPERT, CHAIN, np.zeros(10, int), "literal", k=20)
    assert literal.step.tolist() == [4, -1, 3, -1, 2, -1, 1, -1, 0, -1]
    assert literal.counts == [1, 1, 1, 1, 1, 0]


# Two imperfect episodes in 2-D, expert at the origin. A walks along the x axis from (10, 0) to (1, 0);
# B comes down the line x = 6 from (6, 5) to (6, 1.2), ending 1.2 from A's frame (6, 0). d_min = 1 (A at
# (1, 0)), d_max = 10 (A at (10, 0)), so δ = 0.95 gives r = 1.45: B is only reachable through A.
A_XS = np.arange(10, 0, -1.0)
B_YS = np.array([5.0, 4.0, 3.0, 2.0, 1.2])
STITCH_E = np.zeros((1, 2))
STITCH_O = np.concatenate([np.stack([A_XS, np.zeros(10)], 1), np.stack([np.full(5, 6.0), B_YS], 1)])
STITCH_EP = np.array([0] * 10 + [1] * 5)


@pytest.mark.parametrize(
    ("mode", "a_steps", "b_steps", "counts"),
    [
        # Literal: A gets 2, 4, 6, 8, 10 at steps 0..4. A's (6, 0) enters R at step 3, which makes B's last
        # frame reached, so B's (6, 2) is retrieved at step 3 and (6, 4) at step 4; (6, 5) has no predecessor.
        ("literal", [4, -1, 3, -1, 2, -1, 1, -1, 0, -1], [-1, 4, -1, 3, -1], [1, 1, 1, 2, 2, 0]),
        # Trace: two A frames per step; (6, 0) is retrieved at step 2, so B starts at step 3.
        ("trace", [4, 4, 3, 3, 2, 2, 1, 1, 0, -1], [5, 4, 4, 3, -1], [1, 2, 2, 3, 4, 1, 0]),
    ],
)
def test_stitching_through_another_trajectory(mode, a_steps, b_steps, counts):
    result = run(STITCH_E, STITCH_O, STITCH_EP, mode, k=10)
    assert result.radius == pytest.approx(1.45)
    assert result.step[:10].tolist() == a_steps
    assert result.step[10:].tolist() == b_steps
    assert result.counts == counts
    assert len(result.f_values) == len(counts)
    # B's frames come strictly after A's frame at the junction.
    junction = result.step[4]  # A's (6, 0)
    assert junction >= 0
    assert result.step[10:][result.step[10:] >= 0].min() == junction + 1


def test_stitched_trajectory_is_not_retrieved_without_the_junction():
    # Without A, B is never near the expert set: nothing is retrieved.
    b_only = STITCH_O[10:]
    # A far-away extra episode supplies a d_max different from d_min.
    z_o = np.concatenate([b_only, [[30.0, 30.0]]])
    ep = np.array([1] * 5 + [2])
    for mode in MODES:
        result = run(STITCH_E, z_o, ep, mode, k=10)
        assert result.num_retrieved == 0
        assert result.counts == [0]


def test_small_radius_trace_extends_one_frame_per_step():
    # Expert at the origin, A from (9, 0) to (1, 0) then (0.1, 0); B down x = 5 ending 0.4 above A's (5, 0).
    # d_min = 0.1, d_max = 9, r = 9 - 0.95 * 8.9 = 0.545 < the spacing of 1.
    a = np.stack([np.concatenate([np.arange(9, 0, -1.0), [0.1]]), np.zeros(10)], 1)
    b = np.stack([np.full(6, 5.0), np.array([5.4, 4.4, 3.4, 2.4, 1.4, 0.4])], 1)
    z_o = np.concatenate([a, b])
    ep = np.array([0] * 10 + [1] * 6)
    result = run(STITCH_E, z_o, ep, "trace", k=12)
    assert result.radius == pytest.approx(0.545)
    assert result.step[:10].tolist() == [8, 7, 6, 5, 4, 3, 2, 1, 0, -1]
    assert result.step[10:].tolist() == [9, 8, 7, 6, 5, -1]
    assert result.counts == [1, 1, 1, 1, 1, 2, 2, 2, 2, 1, 0]
    # Literal stalls: the successor of a retrieved frame is 1 > r away, so nothing new is reached.
    literal = run(STITCH_E, z_o, ep, "literal", k=12)
    assert literal.step[:10].tolist() == [-1] * 8 + [0, -1]
    assert literal.step[10:].tolist() == [-1] * 6
    assert literal.counts == [1, 0]


@pytest.mark.parametrize("mode", MODES)
def test_episode_inside_expert_region_retrieves_nothing(mode):
    # Episode 0 lies entirely within r of the expert set (expert-to-expert transitions); episode 1 is far.
    z_o = column([0.3, 0.2, 0.1, 0.05, 10.0, 9.5, 9.0])
    ep = np.array([0, 0, 0, 0, 1, 1, 1])
    result = run(CHAIN_EXPERT, z_o, ep, mode, k=5)
    assert result.expert_like.tolist() == [True] * 4 + [False] * 3
    assert result.num_retrieved == 0
    assert result.counts == [0]
    assert result.f_values.shape == (1, 7)


@pytest.mark.parametrize(
    ("mode", "expected_step", "expected_counts"),
    [
        # Frames at 1.4, 1.2, 1 are within r = 1.45: they are reached but never retrieved; 3 is retrieved.
        ("literal", [-1, 0, -1, -1, -1], [1, 0]),
        # Trace also extends from the retrieved 3 to its predecessor 10, however far it is.
        ("trace", [1, 0, -1, -1, -1], [1, 1, 0]),
    ],
)
def test_frames_within_the_radius_are_never_retrieved(mode, expected_step, expected_counts):
    z_o = column([10.0, 3.0, 1.4, 1.2, 1.0])
    result = run(CHAIN_EXPERT, z_o, np.zeros(5, int), mode, k=5)
    assert result.radius == pytest.approx(1.45)
    assert result.expert_like.tolist() == [False, False, True, True, True]
    assert result.step.tolist() == expected_step
    assert result.counts == expected_counts


@pytest.mark.parametrize("mode", MODES)
def test_first_frame_has_no_predecessor_and_episodes_do_not_leak(mode):
    # Rows: episode 7 at 8, 6, 4 then episode 3 at 1, 10. Episode 3's first frame (1) is reached, but it
    # has no predecessor: the row before it (4) belongs to episode 7 and must not be retrieved.
    z_o = column([8.0, 6.0, 4.0, 1.0, 10.0])
    ep = np.array([7, 7, 7, 3, 3])
    result = run(CHAIN_EXPERT, z_o, ep, mode, k=4)
    assert result.expert_like.tolist() == [False, False, False, True, False]
    assert result.num_retrieved == 0
    assert result.counts == [0]
    # The same rows as one episode: now 4 is the predecessor of 1 and is retrieved at step 0.
    joined = run(CHAIN_EXPERT, z_o, np.zeros(5, int), mode, k=1)
    assert joined.step.tolist() == [-1, -1, 0, -1, -1]


def test_predecessor_valid():
    ep = np.array([0, 0, 0, 5, 5, 2, 1, 1])
    assert predecessor_valid(ep).tolist() == [False, True, True, False, True, False, False, True]
    assert predecessor_valid(np.array([4])).tolist() == [False]


@pytest.mark.parametrize("mode", MODES)
def test_early_stop_counts_and_f_values(mode):
    # The chain is exhausted after step 4 (frame 10 is the first frame); step 5 retrieves nothing.
    result = run(CHAIN_EXPERT, CHAIN, np.zeros(10, int), mode, k=50)
    assert result.counts[-1] == 0
    assert all(c > 0 for c in result.counts[:-1])
    assert result.f_values.shape == (len(result.counts), 10)
    assert len(result.reached_counts) == len(result.counts)
    assert len(result.counts) == 6


def test_k_one_runs_a_single_step():
    result = run(CHAIN_EXPERT, CHAIN, np.zeros(10, int), "trace", k=1)
    assert result.counts == [1]
    assert result.f_values.shape == (1, 10)
    assert result.step.tolist() == [-1] * 8 + [0, -1]


@pytest.mark.parametrize(
    "overrides",
    [
        {"delta": 1.0},
        {"delta": -0.1},
        {"delta": 1.5},
        {"k": 0},
        {"k": -2},
        {"k": 2.5},
        {"gamma": 0.0},
        {"gamma": 1.5},
        {"gamma": -0.5},
        {"mode": "forward"},
        {"query_chunk": 0},
        {"reference_chunk": 0},
        {"dtype": "float16"},
    ],
)
def test_bad_parameters_raise(overrides):
    values = {"delta": 0.95, "k": 3, "gamma": 0.9, **overrides}
    # Construction validates, so a bad config never reaches backward_search.
    with pytest.raises(SBRError):
        SearchConfig(**values)
    with pytest.raises(SBRError):
        backward_search(CHAIN_EXPERT, CHAIN, np.zeros(10, int), SearchConfig(**values))


@pytest.mark.parametrize(
    ("field", "value"),
    [("delta", 1.2), ("k", 0), ("gamma", 0.0), ("mode", "forward"), ("reference_chunk", 0), ("dtype", "x")],
)
def test_parameter_errors_name_the_field_and_no_flag(field, value):
    with pytest.raises(ParameterError) as error:
        SearchConfig(**{field: value})
    assert error.value.parameter == field
    assert field in str(error.value) and "--" not in str(error.value)
    assert str(error.value.for_flag("--x")).startswith("--x: ")
    # validate() runs the same checks again on an existing config.
    config = SearchConfig()
    config.validate()
    object.__setattr__(config, field, value)
    with pytest.raises(ParameterError, match=field):
        config.validate()


def test_delta_message():
    with pytest.raises(ParameterError) as error:
        SearchConfig(delta=1.2)
    assert str(error.value) == "delta (δ) must be in [0, 1), got 1.2. Values near 1 are typical (0.9-0.99)."


def test_boundary_parameters_are_accepted():
    for overrides in ({"delta": 0.0}, {"gamma": 1.0}, {"k": 1}):
        SearchConfig(**overrides).validate()
    result = run(CHAIN_EXPERT, CHAIN, np.zeros(10, int), "trace", gamma=1.0, k=3)
    assert set(result.weight[result.retrieved].tolist()) == {1.0}


def test_bad_inputs_raise():
    ep = np.zeros(10, int)
    cfg = SearchConfig(delta=0.95, k=3)
    with pytest.raises(SBRError):
        backward_search(np.zeros((0, 1)), CHAIN, ep, cfg)
    with pytest.raises(SBRError):
        backward_search(CHAIN_EXPERT, np.zeros((0, 1)), np.zeros(0, int), cfg)
    nan_o = CHAIN.copy()
    nan_o[3, 0] = np.nan
    with pytest.raises(SBRError):
        backward_search(CHAIN_EXPERT, nan_o, ep, cfg)
    with pytest.raises(SBRError):
        backward_search(column([np.nan]), CHAIN, ep, cfg)
    inf_o = CHAIN.copy()
    inf_o[0, 0] = np.inf
    with pytest.raises(SBRError):
        backward_search(CHAIN_EXPERT, inf_o, ep, cfg)
    # Every imperfect frame at distance 1 from the expert set: F is undefined.
    angles = np.linspace(0, 2 * np.pi, 7, endpoint=False)
    circle = np.stack([np.cos(angles), np.sin(angles)], 1)
    with pytest.raises(SBRError):
        backward_search(np.zeros((1, 2)), circle, np.zeros(7, int), cfg)
    with pytest.raises(SBRError):
        backward_search(CHAIN_EXPERT, np.ones((4, 1)), np.zeros(4, int), cfg)
    # Mismatched widths and episode index length.
    with pytest.raises(SBRError):
        backward_search(np.zeros((1, 2)), CHAIN, ep, cfg)
    with pytest.raises(SBRError):
        backward_search(CHAIN_EXPERT, CHAIN, np.zeros(9, int), cfg)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
@pytest.mark.parametrize("scale", [1e-3, 1.0, 1e3])
def test_spread_within_rounding_raises_and_a_tiny_real_spread_works(dtype, scale):
    # Below the line: distances equal up to rounding (a few ulps apart), at any scale.
    eps = float(np.finfo(dtype).eps)
    angles = np.linspace(0, 2 * np.pi, 7, endpoint=False)
    circle = np.stack([np.cos(angles), np.sin(angles)], 1) * (1 + 2 * eps * (np.arange(7) % 2))[:, None]
    cfg = SearchConfig(delta=0.95, k=3, dtype=dtype)
    with pytest.raises(SBRError, match="equally far"):
        backward_search(np.zeros((1, 2)), circle * scale, np.zeros(7, int), cfg)
    # Above it: a relative spread of 1e-3 (far above rounding, far below any real data's) is information.
    tiny = column(1 + 1e-3 * np.arange(10, 0, -1) / 10)
    result = backward_search(CHAIN_EXPERT * scale, tiny * scale, np.zeros(10, int), cfg)
    assert result.d_min == pytest.approx(scale * (1 + 1e-4), rel=1e-5)
    assert result.d_max == pytest.approx(scale * (1 + 1e-3), rel=1e-5)
    # Same chain as the worked example, squeezed: frames 9 (F = 1) and 8 (F = 8/9 < δ) as there.
    assert result.expert_like.tolist() == [False] * 9 + [True]
    assert result.step[8] == 0


def test_scaled_latents_give_the_worked_example():
    for scale in (1e-3, 1e3):
        config = SearchConfig(delta=0.95, k=3, mode="trace")  # float32
        result = backward_search(CHAIN_EXPERT * scale, CHAIN * scale, np.zeros(10, int), config)
        assert result.step.tolist() == [-1, -1, -1, -1, 2, 2, 1, 1, 0, -1]
        assert result.radius == pytest.approx(1.45 * scale, rel=1e-5)


# --------------------------------------------------------------------------------------------------
# Brute force
# --------------------------------------------------------------------------------------------------


def brute_force_search(z_e, z_o, ep, delta, k_steps, gamma, mode):
    """method.md's equations, literally: full distance matrix, F_k against the whole R^k, Python sets."""
    z_e = np.asarray(z_e, np.float64)
    z_o = np.asarray(z_o, np.float64)
    n = len(z_o)
    d_oe = np.sqrt(((z_o[:, None, :] - z_e[None, :, :]) ** 2).sum(-1))  # (N_o, N_e)
    d_oo = np.sqrt(((z_o[:, None, :] - z_o[None, :, :]) ** 2).sum(-1))  # (N_o, N_o)
    d0 = d_oe.min(axis=1)
    d_min, d_max = d0.min(), d0.max()

    def pred(x):
        return x - 1 if x > 0 and ep[x - 1] == ep[x] else None

    retrieved: set[int] = set()  # D_u = ∪ U^k; R^k = D_e ∪ retrieved
    remaining = set(range(n))  # O^k
    step = [NOT_RETRIEVED] * n
    f_rows, counts, reached_counts = [], [], []
    expert_like: set[int] = set()
    margin = np.inf
    for k in range(k_steps):
        d = d0.copy()
        if retrieved:
            d = np.minimum(d, d_oo[:, sorted(retrieved)].min(axis=1))
        f = (d_max - d) / (d_max - d_min)
        f_rows.append(f)
        margin = min(margin, np.abs(f - delta).min())
        above = {x for x in range(n) if f[x] > delta}
        if k == 0:
            expert_like = set(above)
        if mode == "literal":
            reached = above & remaining
            u = {pred(x) for x in reached if pred(x) is not None} - above
        else:
            reached = above
            u = {pred(x) for x in reached if pred(x) is not None} - expert_like - retrieved
        reached_counts.append(len(reached))
        counts.append(len(u))
        if not u:
            break
        for x in u:
            step[x] = k
        retrieved |= u
        remaining -= u
    weight = [gamma**s if s >= 0 else 0.0 for s in step]
    return {
        "step": np.array(step),
        "weight": np.array(weight),
        "f_values": np.stack(f_rows),
        "counts": counts,
        "reached_counts": reached_counts,
        "expert_like": np.array([x in expert_like for x in range(n)]),
        "d_min": d_min,
        "d_max": d_max,
        "radius": d_max - delta * (d_max - d_min),
        "margin": margin,
    }


@st.composite
def datasets(draw):
    seed = draw(st.integers(0, 2**32 - 1))
    dim = draw(st.integers(1, 4))
    lengths = draw(st.lists(st.integers(1, 12), min_size=1, max_size=5))
    n_expert = draw(st.integers(1, 6))
    rng = np.random.default_rng(seed)
    # Random walks drifting toward the expert region, so the search has something to find.
    z_e = rng.normal(size=(n_expert, dim))
    episodes = []
    for length in lengths:
        start = rng.normal(size=dim) * 3
        target = z_e[rng.integers(n_expert)]
        frac = np.linspace(0, 1, length)[:, None]
        walk = start + frac * (target - start) + np.cumsum(rng.normal(size=(length, dim)) * 0.3, axis=0)
        episodes.append(walk)
    z_o = np.concatenate(episodes)
    # Arbitrary, possibly non-sorted episode ids; consecutive episodes always differ.
    ids = rng.permutation(100)[: len(lengths)]
    ep = np.concatenate([np.full(n, i) for n, i in zip(lengths, ids, strict=True)])
    assume(len(z_o) >= 2)
    d0 = np.sqrt(((z_o[:, None] - z_e[None]) ** 2).sum(-1)).min(1)
    assume(d0.max() - d0.min() > 1e-6)
    return z_e, z_o, ep


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(
    data=datasets(),
    delta=st.floats(0.5, 0.99),
    k=st.integers(1, 6),
    gamma=st.floats(0.1, 1.0),
    mode=st.sampled_from(MODES),
    query_chunk=st.sampled_from([1, 3, 7]),
    reference_chunk=st.sampled_from([1, 3, 7, 1000]),
)
def test_matches_brute_force(data, delta, k, gamma, mode, query_chunk, reference_chunk):
    z_e, z_o, ep = data
    expected = brute_force_search(z_e, z_o, ep, delta, k, gamma, mode)
    # Skip the measure-zero cases where some F is within rounding of δ.
    assume(expected["margin"] > 1e-9)
    config = SearchConfig(
        delta=delta,
        k=k,
        gamma=gamma,
        mode=mode,
        dtype="float64",
        query_chunk=query_chunk,
        reference_chunk=reference_chunk,
    )
    result = backward_search(z_e, z_o, ep, config)
    np.testing.assert_array_equal(result.step, expected["step"])
    assert result.counts == expected["counts"]
    assert result.reached_counts == expected["reached_counts"]
    np.testing.assert_array_equal(result.expert_like, expected["expert_like"])
    assert result.f_values.shape == expected["f_values"].shape
    np.testing.assert_allclose(result.f_values, expected["f_values"], atol=1e-5)
    np.testing.assert_allclose(result.weight, expected["weight"], rtol=1e-6)
    assert result.d_min == pytest.approx(expected["d_min"], abs=1e-9)
    assert result.d_max == pytest.approx(expected["d_max"], abs=1e-9)
    assert result.radius == pytest.approx(expected["radius"], abs=1e-9)
    # Invariants of the rules themselves.
    got = result.step >= 0
    if mode == "literal":
        # A frame retrieved at step k was outside the radius at step k.
        assert np.all(result.f_values[result.step[got], np.flatnonzero(got)] <= np.float32(delta))
    # A retrieved frame is never expert-like, and never the last frame of its episode (it is always the
    # predecessor of a reached frame of the same episode).
    assert not np.any(got & result.expert_like)
    last_of_episode = np.append(ep[1:] != ep[:-1], True)
    assert not np.any(got & last_of_episode)


def random_walk_data(seed, n_episodes=6, length=15, dim=3, n_expert=5):
    rng = np.random.default_rng(seed)
    z_e = rng.normal(size=(n_expert, dim))
    frac = np.linspace(0, 1, length)[:, None]
    episodes = []
    for _ in range(n_episodes):
        start, target = rng.normal(size=dim) * 3, z_e[rng.integers(n_expert)]
        episodes.append(start + frac * (target - start) + np.cumsum(rng.normal(size=(length, dim)) * 0.2, 0))
    return z_e, np.concatenate(episodes), np.repeat(np.arange(n_episodes), length)


@pytest.mark.parametrize("mode", MODES)
def test_result_does_not_depend_on_chunking_and_is_deterministic(mode):
    z_e, z_o, ep = random_walk_data(3)
    results = []
    for qc, rc in [(1, 1), (3, 7), (7, 3), (8192, 8192)]:
        config = SearchConfig(delta=0.9, k=8, mode=mode, dtype="float64", query_chunk=qc, reference_chunk=rc)
        results.append(backward_search(z_e, z_o, ep, config))
    assert results[0].num_retrieved > 5  # the case is not trivial
    for other in results[1:]:
        np.testing.assert_array_equal(other.step, results[0].step)
        assert other.counts == results[0].counts
        np.testing.assert_allclose(other.f_values, results[0].f_values, atol=1e-6)
    config = SearchConfig(delta=0.9, k=8, mode=mode, query_chunk=5, reference_chunk=11)
    first, second = backward_search(z_e, z_o, ep, config), backward_search(z_e, z_o, ep, config)
    np.testing.assert_array_equal(first.step, second.step)
    np.testing.assert_array_equal(first.f_values, second.f_values)
    np.testing.assert_array_equal(first.weight, second.weight)
    assert first.counts == second.counts
    assert first.radius == second.radius


def test_torch_input_equals_numpy_input():
    z_e, z_o, ep = random_walk_data(5)
    config = SearchConfig(delta=0.9, k=5, dtype="float64")
    a = backward_search(z_e, z_o, ep, config)
    b = backward_search(torch.from_numpy(z_e), torch.from_numpy(z_o), ep, config)
    np.testing.assert_array_equal(a.step, b.step)


def test_default_float32_search_is_translation_invariant():
    rng = np.random.default_rng(1)
    dim, n_episodes, length = 16, 20, 30
    z_o = np.concatenate(
        [
            rng.normal(size=dim) * 3 + np.cumsum(rng.normal(size=(length, dim)) * 0.1, 0)
            for _ in range(n_episodes)
        ]
    )
    ep = np.repeat(np.arange(n_episodes), length)
    z_e = z_o[rng.choice(len(z_o), 40)] + rng.normal(size=(40, dim)) * 0.05
    # δ 0.93 keeps every F at least 5e-5 from δ in float64, ~10x float32's rounding of F on this data
    # (its nearest distance, 0.12, carries the matrix form's error): the verdicts cannot depend on a kernel.
    delta = 0.93
    assert brute_force_search(z_e, z_o, ep, delta, 10, 0.9, "trace")["margin"] > 5e-5
    config = SearchConfig(delta=delta, k=10, mode="trace")  # default dtype float32
    reference = backward_search(z_e, z_o, ep, SearchConfig(delta=delta, k=10, mode="trace", dtype="float64"))
    assert reference.num_retrieved > 20  # the case is not trivial
    centred = backward_search(z_e, z_o, ep, config)
    np.testing.assert_array_equal(centred.step, reference.step)  # holds at the origin
    # Far from the origin: without centring, float32 gets dozens of frames wrong at this shift.
    shifted = backward_search(z_e + 100.0, z_o + 100.0, ep, config)
    np.testing.assert_array_equal(shifted.step, reference.step)


# --------------------------------------------------------------------------------------------------
# nearest_distances
# --------------------------------------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 40),
    m=st.integers(1, 40),
    m2=st.integers(1, 20),
    dim=st.integers(1, 5),
    query_chunk=st.sampled_from([1, 3, 7, 13, 100]),
    reference_chunk=st.sampled_from([1, 2, 5, 7, 100]),
)
def test_nearest_distances_matches_full_matrix(seed, n, m, m2, dim, query_chunk, reference_chunk):
    rng = np.random.default_rng(seed)
    q, r, r2 = rng.normal(size=(n, dim)), rng.normal(size=(m, dim)), rng.normal(size=(m2, dim))
    full = np.sqrt(((q[:, None] - r[None]) ** 2).sum(-1))
    got = nearest_distances(torch.from_numpy(q), torch.from_numpy(r), query_chunk, reference_chunk)
    assert got.shape == (n,)
    np.testing.assert_allclose(got.numpy(), full.min(1), atol=1e-7)
    # Incremental update: min over the union of both reference sets, written in place.
    out = got.clone()
    returned = nearest_distances(
        torch.from_numpy(q), torch.from_numpy(r2), query_chunk, reference_chunk, out=out
    )
    assert returned is out
    union = np.concatenate([r, r2])
    np.testing.assert_allclose(
        out.numpy(), np.sqrt(((q[:, None] - union[None]) ** 2).sum(-1)).min(1), atol=1e-7
    )


def test_nearest_distances_empty_reference_raises():
    with pytest.raises(SBRError):
        nearest_distances(torch.zeros(3, 2), torch.zeros(0, 2))
