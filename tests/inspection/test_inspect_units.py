"""The pieces of `inspect` that need no dataset: latent maps, frame labels, episode lists, colours."""

from __future__ import annotations

import numpy as np
import pytest

from lerobot_sbr.datasets.retrieval_output import EXPERT_SOURCE, MAIN_SOURCE
from lerobot_sbr.errors import SBRError
from lerobot_sbr.inspection.episodes import timeline_name
from lerobot_sbr.inspection.latent_map import latent_map, pca, tsne
from lerobot_sbr.inspection.output import (
    EXPERT,
    REACHED,
    REJECTED,
    RETRIEVED,
    frame_table,
    parse_episode_selection,
    step_color,
)
from lerobot_sbr.inspection.recording_logger import lane_classes


def _nn_agreement(y: np.ndarray, labels: np.ndarray) -> float:
    d = ((y[:, None] - y[None]) ** 2).sum(-1)
    np.fill_diagonal(d, np.inf)
    return float((labels[d.argmin(1)] == labels).mean())


def _blobs(n: int = 60, dims: int = 10, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    centres = np.array([0.0, 8.0, -8.0])
    x = np.concatenate([rng.normal(c, 1.0, (n, dims)) for c in centres])
    return x, np.repeat(np.arange(3), n)


def test_pca_of_planar_data_keeps_every_distance():
    rng = np.random.default_rng(0)
    plane = rng.normal(size=(200, 2)) * [3.0, 1.0]
    basis, _ = np.linalg.qr(rng.normal(size=(16, 2)))
    x = plane @ basis.T + 5.0
    coords, explained = pca(x)
    dist = lambda a: np.linalg.norm(a[:, None] - a[None], axis=-1)  # noqa: E731
    np.testing.assert_allclose(dist(coords), dist(plane), atol=1e-8)
    assert explained.sum() == pytest.approx(1.0)
    assert explained[0] > explained[1]
    # Deterministic orientation: the same input (any row order) gives the same axes.
    perm = rng.permutation(200)
    np.testing.assert_allclose(pca(x[perm])[0], coords[perm], atol=1e-8)


def test_pca_pads_low_dimensional_input():
    coords, explained = pca(np.arange(10.0)[:, None])
    assert coords.shape == (10, 2) and np.all(coords[:, 1] == 0) and explained[1] == 0


def test_tsne_separates_clusters_exactly_and_on_a_subsample():
    x, labels = _blobs()
    y = tsne(x)
    assert y.shape == (180, 2) and np.isfinite(y).all()
    assert _nn_agreement(y, labels) == 1.0
    # Above max_points: t-SNE of a sample, the rest placed by neighbours; clusters must survive.
    y_sub = tsne(x, max_points=45)
    assert y_sub.shape == (180, 2) and np.isfinite(y_sub).all()
    assert _nn_agreement(y_sub, labels) >= 0.97
    np.testing.assert_allclose(tsne(x, iterations=300), tsne(x, iterations=300))  # deterministic


def test_latent_map_rejects_bad_input():
    with pytest.raises(SBRError, match="Unknown latent map"):
        latent_map(np.zeros((3, 2)), "umap")
    with pytest.raises(SBRError, match="NaN or inf"):
        latent_map(np.array([[0.0, np.nan], [1.0, 2.0]]))
    lmap = latent_map(_blobs(10)[0], "pca")
    assert lmap.coords.shape == (30, 2) and lmap.coords.dtype == np.float32 and "PCA" in lmap.description


def _arrays() -> dict[str, np.ndarray]:
    """Episode 0 (4 frames) expert; episode 1 (5 frames) imperfect with two search steps run."""
    imperfect = np.arange(4, 9)
    return {
        "latents": np.zeros((9, 2), np.float32),
        "source": np.zeros(9, np.int8),
        "episode_index": np.array([0] * 4 + [1] * 5),
        "frame_index": np.array([0, 1, 2, 3, 0, 1, 2, 3, 4]),
        "is_expert": np.arange(9) < 4,
        "imperfect_rows": imperfect,
        # frame:          0     1     2     3     4
        "f_values": np.array([[0.1, 0.2, 0.5, 0.97, 0.3], [0.1, 0.93, 0.96, 0.97, 0.3]], np.float32),
        "step": np.array([-1, 1, 0, -1, -1]),
        "weight": np.array([0, 0.9, 1.0, 0, 0], np.float32),
        "expert_like": np.array([False, False, False, True, False]),
        "delta": np.float64(0.9),
    }


def test_frame_table_labels_every_frame():
    table = frame_table(_arrays(), {"parameters": {"k": 10}, "segments": []})
    assert table.category[:4].tolist() == [EXPERT] * 4
    # frame 0 never reached, 1 and 2 retrieved at steps 1 and 0, 3 expert-like, 4 never reached.
    assert table.category[4:].tolist() == [REJECTED, RETRIEVED + 1, RETRIEVED, REACHED, REJECTED]
    assert table.weight.tolist() == pytest.approx([1, 1, 1, 1, 0, 0.9, 1.0, 0, 0])
    assert np.isnan(table.criterion[:, :4]).all() and table.criterion[1, 5] == pytest.approx(0.93)
    assert table.num_steps == 2 and table.threshold == 0.9
    assert table.episode_rows(MAIN_SOURCE, 1).tolist() == [4, 5, 6, 7, 8]


def test_frame_table_refuses_inconsistent_arrays():
    arrays = _arrays()
    arrays["f_values"] = arrays["f_values"][:, :3]
    with pytest.raises(SBRError, match="inconsistent"):
        frame_table(arrays, {"parameters": {}})


def test_lanes_mark_context_frames_inside_segments():
    from lerobot_sbr.inspection.episodes import EpisodeView

    report = {"segments": [{"source_episode": 1, "start": 0, "end": 3, "steps": [0, 1]}]}
    table = frame_table(_arrays(), {"parameters": {}, **report})
    view = EpisodeView(MAIN_SOURCE, 1, table.episode_rows(MAIN_SOURCE, 1), slice(4, 9), False, "ep001")
    from lerobot_sbr.inspection.output import CONTEXT

    assert lane_classes(table, view, report).tolist() == [
        CONTEXT,
        RETRIEVED + 1,
        RETRIEVED,
        CONTEXT,
        REJECTED,
    ]


def test_episode_selection():
    arrays = _arrays()
    arrays["source"] = np.array([1] * 4 + [0] * 5, np.int8)  # episode 0 from a separate expert dataset
    table = frame_table(arrays, {"parameters": {}})
    assert parse_episode_selection(None, table) == [(MAIN_SOURCE, 1), (EXPERT_SOURCE, 0)]
    assert parse_episode_selection("1, e0", table) == [(MAIN_SOURCE, 1), (EXPERT_SOURCE, 0)]
    with pytest.raises(SBRError, match=r"names \['0'\].*expert-dataset episodes e0-e0"):
        parse_episode_selection("0", table)
    with pytest.raises(SBRError, match="Cannot read"):
        parse_episode_selection("2-1", table)
    with pytest.raises(SBRError, match="empty"):
        parse_episode_selection(" , ", table)


def test_timeline_names_and_step_colours():
    assert timeline_name(MAIN_SOURCE, 5, False, 3) == "ep005"
    assert timeline_name(MAIN_SOURCE, 1, True, 3) == "ep001_expert"
    assert timeline_name(EXPERT_SOURCE, 2, True, 4) == "expert_ds_ep0002"
    colours = [step_color(k, 5) for k in range(5)]
    assert len(set(colours)) == 5 and colours[0] == (65, 4, 157) and colours[-1] == (248, 205, 37)
    assert step_color(0, 1) == colours[0]


@pytest.mark.parametrize("from_columns", [False, True])
def test_the_summary_says_which_episode_numbers_are_used(tmp_path, from_columns):
    from lerobot_sbr.inspection.recording import InspectResult

    result = InspectResult(tmp_path, [], 0, 0, "Saved to x.rrd", 0.0, from_columns=from_columns)
    line = result.lines()[2]
    if from_columns:
        assert "the output dataset's own" in line and "sbr.source_episode" in line
    else:
        assert "the source dataset's, not the output's" in line and "segments[].output_episode" in line
