"""The faiss backend of the backward search against the exact one, its settings and its agreement check."""

from __future__ import annotations

import builtins
import sys

import numpy as np
import pytest
import torch

from benchmarks.search_scaling import make_latents
from lerobot_sbr.engine import faiss_search
from lerobot_sbr.engine.search import BackendAgreement, SearchConfig, backward_search
from lerobot_sbr.errors import ParameterError, SBRError

pytest.importorskip("faiss")


@pytest.fixture(autouse=True)
def one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def jaccard(a: np.ndarray, b: np.ndarray) -> float:
    union = int((a | b).sum())
    return 1.0 if union == 0 else int((a & b).sum()) / union


def random_walks(seed: int, n_episodes: int = 40, length: int = 60, dim: int = 6, n_expert: int = 300):
    """Random-walk imperfect episodes and a random-walk expert set, float32."""
    rng = np.random.default_rng(seed)
    starts = rng.normal(0, 3, size=(n_episodes, 1, dim))
    z_o = (starts + np.cumsum(rng.normal(0, 0.3, size=(n_episodes, length, dim)), axis=1)).reshape(-1, dim)
    z_e = np.cumsum(rng.normal(0, 0.3, size=(n_expert, dim)), axis=0)
    ep = np.repeat(np.arange(n_episodes), length)
    return z_e.astype(np.float32), z_o.astype(np.float32), ep


def both(z_e, z_o, ep, **kwargs):
    exact = backward_search(z_e, z_o, ep, SearchConfig(**kwargs))
    approx = backward_search(z_e, z_o, ep, SearchConfig(backend="faiss", **kwargs))
    return exact, approx


# --------------------------------------------------------------------------------------------------
# Same retrieved sets
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("mode", ["literal", "trace"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_flat_faiss_gives_the_exact_result(seed, mode):
    z_e, z_o, ep = random_walks(seed)
    exact, approx = both(z_e, z_o, ep, mode=mode, k=6, delta=0.9)
    assert approx.backend == "faiss" and exact.backend == "exact" and exact.agreement is None
    assert exact.num_retrieved > 0
    np.testing.assert_array_equal(approx.step, exact.step)
    np.testing.assert_array_equal(approx.expert_like, exact.expert_like)
    assert approx.counts == exact.counts
    assert approx.reached_counts == exact.reached_counts
    assert approx.radius == pytest.approx(exact.radius, rel=1e-5)
    assert approx.d_min == pytest.approx(exact.d_min, rel=1e-5, abs=1e-6)
    assert approx.d_max == pytest.approx(exact.d_max, rel=1e-5)
    np.testing.assert_allclose(approx.f_values[0], exact.f_values[0], atol=1e-4)
    np.testing.assert_allclose(approx.weight, exact.weight, rtol=1e-6)


def test_worked_example_chain():
    # method.md's worked example: one episode at 10, 9, ..., 1 and the expert at 0 (float64 search).
    chain = np.arange(10, 0, -1, dtype=float)[:, None]
    kwargs = {"delta": 0.95, "k": 3, "gamma": 0.8, "dtype": "float64"}
    exact, approx = both(np.zeros((1, 1)), chain, np.zeros(10, int), **kwargs)
    assert approx.step.tolist() == exact.step.tolist() == [-1, -1, -1, -1, 2, 2, 1, 1, 0, -1]
    assert approx.radius == pytest.approx(1.45)


@pytest.mark.parametrize("mode", ["literal", "trace"])
def test_ivf_faiss_keeps_the_exact_retrieved_set(mode):
    data = make_latents(20_000, 4_000, seed=3)
    kwargs = {"mode": mode, "k": 10, "faiss_index": "ivf"}
    exact, approx = both(data.expert, data.imperfect, data.imperfect_episode_index, **kwargs)
    assert exact.num_retrieved > 100
    assert jaccard(approx.retrieved, exact.retrieved) >= 0.99
    assert approx.radius == pytest.approx(exact.radius, rel=1e-4)
    assert approx.agreement is not None and approx.agreement.final_agreement >= 0.99


def test_ivf_index_is_used_above_the_flat_limit(monkeypatch):
    monkeypatch.setattr(faiss_search, "FLAT_MAX", 1_000)
    z_e, z_o, ep = random_walks(4, n_episodes=60, n_expert=2_000)
    search = faiss_search.FaissReferenceSearch(
        torch.from_numpy(z_e), torch.from_numpy(z_o), torch.zeros(z_e.shape[1])
    )
    assert search.expert_index.kind == "ivf" and search.imperfect_index.kind == "ivf"
    assert search.imperfect_index.nlist == faiss_search.auto_nlist(len(z_o))
    exact, approx = both(z_e, z_o, ep, k=5, delta=0.9)
    assert jaccard(approx.retrieved, exact.retrieved) >= 0.99


def test_borderline_frames_get_their_exact_distance_to_the_grown_reference_set():
    z_e, z_o, ep = random_walks(5)
    center = torch.zeros(z_e.shape[1])
    search = faiss_search.FaissReferenceSearch(
        torch.from_numpy(z_e), torch.from_numpy(z_o), center, margin=0.05
    )
    d0 = search.expert_distances()
    radius = float(np.quantile(d0, 0.2))
    search.start(radius)
    d = search.add_references(np.flatnonzero(d0 < radius * 0.5)[:200])
    d = search.add_references(np.flatnonzero((d < radius) & (d > 0))[:200])
    references = np.concatenate([z_e, z_o[search._is_reference]]).astype(np.float64)
    rows = np.flatnonzero(d > 0)
    brute = np.sqrt(((z_o[rows, None, :].astype(np.float64) - references[None]) ** 2).sum(-1)).min(1)
    assert (d[rows] >= brute * (1 - 1e-4)).all()  # faiss distances are to real references: upper bounds
    border = np.abs(brute - radius) <= 0.02 * radius
    assert border.sum() > 20
    np.testing.assert_array_equal(d[rows][border] < radius, brute[border] < radius)  # decided as exact does
    unreached = border & (d[rows] >= radius)  # their distance decides whether a later step reaches them
    np.testing.assert_allclose(d[rows][unreached], brute[unreached], rtol=1e-4)


def test_ivf_lists_filled_list_by_list_hold_what_faiss_add_would(monkeypatch):
    z = torch.from_numpy(random_walks(6, n_episodes=60)[1])
    center = z.mean(0)
    faiss = faiss_search.import_faiss()
    built = faiss_search.LatentIndex(faiss, z, center, "ivf", nprobe=4)

    def by_add(self, z, center, lists):
        self.index.add(faiss_search._centred_rows(z, center, slice(None)))

    monkeypatch.setattr(faiss_search.LatentIndex, "_fill_lists", by_add)
    added = faiss_search.LatentIndex(faiss, z, center, "ivf", nprobe=4)
    assert built.kind == "ivf" and built.index.ntotal == added.index.ntotal == len(z)
    x = faiss_search._centred_rows(z, center, slice(0, 500))
    for a, b in zip(built.within_lists(x, 1.0), added.within_lists(x, 1.0), strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(built.nearest(x)[1], added.nearest(x)[1])


def test_auto_nlist():
    assert faiss_search.auto_nlist(50_000) == 1024
    assert faiss_search.auto_nlist(1_000_000) == 4096
    for n in (100, 1_000, 10_000, 10_000_000):
        assert n // faiss_search.auto_nlist(n) >= faiss_search.TRAIN_PER_LIST
    # Too few vectors for MIN_LISTS lists of 40: the index is flat.
    z = torch.randn(200, 3)
    index = faiss_search.LatentIndex(faiss_search.import_faiss(), z, torch.zeros(3), "ivf", 16)
    assert index.kind == "flat" and index.nlist == 0


def test_d_max_is_certified_exact():
    data = make_latents(20_000, 4_000, seed=5)
    exact, approx = both(
        data.expert, data.imperfect, data.imperfect_episode_index, faiss_index="ivf", faiss_nprobe=1
    )
    assert approx.d_max == pytest.approx(exact.d_max, rel=1e-5)


def test_no_spread_raises_as_exact_does():
    z = np.ones((5, 3), np.float32)
    with pytest.raises(SBRError, match="equally far"):
        backward_search(z, z + 1, np.zeros(5, int), SearchConfig(backend="faiss"))


# --------------------------------------------------------------------------------------------------
# Agreement
# --------------------------------------------------------------------------------------------------


def test_agreement_of_flat_faiss_is_total():
    z_e, z_o, ep = random_walks(6)
    result = backward_search(z_e, z_o, ep, SearchConfig(backend="faiss", agreement_sample=500, delta=0.9))
    agreement = result.agreement
    assert isinstance(agreement, BackendAgreement)
    assert agreement.sample_size == 500
    assert agreement.expert_agreement == 1.0 and agreement.final_agreement == 1.0
    assert 0 <= agreement.mean_relative_error <= agreement.max_relative_error < 1e-4
    assert "agreement" in result.seconds


def test_agreement_sample_larger_than_the_data_and_zero():
    z_e, z_o, ep = random_walks(7, n_episodes=5)
    assert backward_search(
        z_e, z_o, ep, SearchConfig(backend="faiss", agreement_sample=10**6)
    ).agreement.sample_size == len(z_o)
    assert backward_search(z_e, z_o, ep, SearchConfig(backend="faiss", agreement_sample=0)).agreement is None


def test_agreement_sees_wrong_distances():
    z_e, z_o, _ = random_walks(8)
    search = faiss_search.FaissReferenceSearch(
        torch.from_numpy(z_e), torch.from_numpy(z_o), torch.zeros(z_e.shape[1]), agreement_sample=400
    )
    d = search.expert_distances()
    radius = float(np.median(d))
    search.start(radius)
    search._sample_d0 = search._sample_d0 * 2  # pretend the index over-estimated every distance twofold
    agreement = search.agreement()
    exact = search.exact_distances(search._sample, "experts")
    assert agreement.max_relative_error == pytest.approx(1.0, rel=1e-4)
    assert agreement.expert_agreement == pytest.approx(np.mean((2 * exact < radius) == (exact < radius)))
    assert agreement.expert_agreement < 1.0


# --------------------------------------------------------------------------------------------------
# Settings and the missing package
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("backend", "annoy"),
        ("faiss_index", "hnsw"),
        ("faiss_nprobe", 0),
        ("faiss_nprobe", 2.5),
        ("faiss_margin", -0.1),
        ("faiss_margin", 1.0),
        ("agreement_sample", -1),
    ],
)
def test_bad_backend_settings_raise(field, value):
    with pytest.raises(ParameterError) as error:
        SearchConfig(**{field: value})
    assert error.value.parameter == field and field in str(error.value)


def test_unknown_backend_lists_the_choices():
    with pytest.raises(ParameterError, match="exact, faiss"):
        SearchConfig(backend="annoy")


def test_default_backend_is_exact():
    config = SearchConfig()
    assert config.backend == "exact" and config.faiss_index == "auto"
    SearchConfig(backend="faiss", faiss_index="flat", faiss_nprobe=1, faiss_margin=0.0).validate()


def test_missing_faiss_names_the_package(monkeypatch):
    real_import = builtins.__import__

    def no_faiss(name, *args, **kwargs):
        if name == "faiss" or name.startswith("faiss."):
            raise ImportError("No module named 'faiss'")
        return real_import(name, *args, **kwargs)

    monkeypatch.delitem(sys.modules, "faiss", raising=False)
    monkeypatch.setattr(builtins, "__import__", no_faiss)
    z_e, z_o, ep = random_walks(9, n_episodes=3)
    with pytest.raises(SBRError, match="pip install faiss-cpu") as error:
        backward_search(z_e, z_o, ep, SearchConfig(backend="faiss"))
    assert "lerobot_policy_sbr[faiss]" in str(error.value)
    # The exact backend does not need faiss.
    assert backward_search(z_e, z_o, ep, SearchConfig(delta=0.5)).step.shape == (len(z_o),)
