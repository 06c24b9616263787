"""The on-disk format of a retrieval output: report and arrays round-trip, and damaged files are named."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lerobot_sbr.constants import ARRAYS_NAME, REPORT_NAME
from lerobot_sbr.datasets.retrieval_output import RetrievalArrays, RetrievalReport, segments_of
from lerobot_sbr.errors import SBRError


def _report() -> RetrievalReport:
    return RetrievalReport(
        source={"repo_id": "u/ds"},
        expert_source=None,
        expert_episodes=[0],
        imperfect_episodes=[1, 2],
        parameters={"delta": 0.95, "method": "sbr"},
        search={"0.95": {"radius": 1.5}},
        segments=[{"source_episode": 2, "start": 5}, {"source_episode": 2, "start": 1}],
    )


def _arrays(n: int = 6, n_o: int = 4) -> RetrievalArrays:
    rng = np.random.default_rng(0)
    return RetrievalArrays(
        latents=rng.normal(size=(n, 3)).astype(np.float32),
        source=np.zeros(n, np.int8),
        episode_index=np.repeat([0, 1], n // 2),
        frame_index=np.tile(np.arange(n // 2), 2),
        is_expert=np.arange(n) < n - n_o,
        imperfect_rows=np.arange(n - n_o, n),
        f_values=rng.random((2, n_o)).astype(np.float32),
        step=np.array([0, -1, 1, -1]),
        weight=np.array([1, 0, 0.9, 0], np.float32),
        expert_like=np.zeros(n_o, bool),
        radius=np.float64(1.5),
        delta=np.float64(0.95),
    )


def test_report_round_trip_keeps_key_order_nulls_and_unknown_keys(tmp_path):
    report = _report()
    report.extra["from_a_newer_version"] = 1
    report.save(tmp_path)
    written = json.loads((tmp_path / REPORT_NAME).read_text())
    assert list(written) == [
        "source", "expert_source", "expert_episodes", "imperfect_episodes", "parameters", "search",
        "segments", "from_a_newer_version",
    ]  # fmt: skip
    assert written["expert_source"] is None
    loaded = RetrievalReport.load(tmp_path)
    assert loaded.to_dict() == written
    assert loaded["segments"] == report.segments and "output" not in loaded
    assert loaded.get("output", {}) == {}
    assert loaded.method == "sbr" and loaded.search_summary == {"radius": 1.5}
    assert [s["start"] for s in segments_of(loaded, 2)] == [1, 5]


@pytest.mark.parametrize(
    ("text", "message"),
    [("not json", "cannot be read"), ("[1, 2]", "not a JSON object"), ('{"source": {}}', "lacks")],
)
def test_bad_report_is_named(tmp_path, text, message):
    (tmp_path / REPORT_NAME).write_text(text)
    with pytest.raises(SBRError, match=message):
        RetrievalReport.load(tmp_path)


def test_arrays_round_trip(tmp_path):
    arrays = _arrays()
    arrays.save(tmp_path)
    loaded = RetrievalArrays.load(tmp_path)
    assert list(loaded) == list(arrays)
    for key in arrays:
        np.testing.assert_array_equal(loaded[key], arrays[key])
        assert loaded[key].dtype == np.asarray(arrays[key]).dtype


def test_arrays_of_older_versions_and_damaged_files(tmp_path):
    old = dict(_arrays())
    del old["radius"]
    np.savez(tmp_path / ARRAYS_NAME, **old)
    assert np.isnan(RetrievalArrays.load(tmp_path).radius)
    del old["f_values"]
    np.savez(tmp_path / ARRAYS_NAME, **old)
    with pytest.raises(SBRError, match=r"lacks \['f_values'\]"):
        RetrievalArrays.load(tmp_path)
    short = dict(_arrays())
    short["frame_index"] = short["frame_index"][:-1]
    np.savez(tmp_path / ARRAYS_NAME, **short)
    with pytest.raises(SBRError, match="inconsistent"):
        RetrievalArrays.load(tmp_path)
    data = bytearray((tmp_path / ARRAYS_NAME).read_bytes())
    (tmp_path / ARRAYS_NAME).write_bytes(bytes(data[: len(data) // 2]))
    with pytest.raises(SBRError, match="damaged"):
        RetrievalArrays.load(tmp_path)


def test_source_entries_of_reports_with_and_without_priors():
    from lerobot_sbr.datasets.retrieval_output import segments_of, source_entries

    sources = [
        {"index": 0, "name": "main", "role": "main", "repo_id": "r/main", "root": "/m"},
        {"index": 1, "name": "p1", "role": "prior", "repo_id": "r/p", "root": "/p"},
    ]
    assert source_entries({"sources": sources}) == sources
    old = {"source": {"repo_id": "r/main", "root": "/m"}, "expert_source": None}
    assert source_entries(old) == [
        {"index": 0, "name": "main", "role": "main", "repo_id": "r/main", "root": "/m"}
    ]
    with_expert = old | {"expert_source": {"repo_id": "r/e", "root": "/e"}}
    assert [(s["index"], s["role"]) for s in source_entries(with_expert)] == [(0, "main"), (1, "expert")]
    segments = [
        {"source_episode": 3, "start": 5},
        {"source": 1, "source_episode": 3, "start": 0},
        {"source": 0, "source_episode": 3, "start": 1},
    ]
    assert [s["start"] for s in segments_of({"segments": segments}, 3)] == [1, 5]  # no "source": the main one
    assert [s["start"] for s in segments_of({"segments": segments}, 3, source=1)] == [0]
