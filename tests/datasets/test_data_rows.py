"""EpisodeRowsWriter: LeRobot's schema and file layout for the rows of the range path."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pyarrow.parquet as pq

from lerobot_sbr.datasets.data_rows import EpisodeRowsWriter

FEATURES = {
    "observation.state": {"dtype": "float32", "shape": (3,), "names": None},
    "sbr.weight": {"dtype": "float32", "shape": (1,), "names": None},
    "timestamp": {"dtype": "float32", "shape": (1,), "names": None},
    "index": {"dtype": "int64", "shape": (1,), "names": None},
}


def _meta(root: Path, size_mb: float) -> SimpleNamespace:
    return SimpleNamespace(
        root=root,
        features=FEATURES,
        data_path="data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        chunks_size=2,
        data_files_size_in_mb=size_mb,
    )


def _columns(start: int, n: int) -> dict:
    return {
        "observation.state": np.arange(3 * n, dtype=np.float32).reshape(n, 3) + start,
        "sbr.weight": np.full(n, 0.5, np.float32),
        "timestamp": np.arange(n, dtype=np.float32) / 10,
        "index": np.arange(start, start + n, dtype=np.int64),
    }


def test_rows_round_trip_with_the_hf_schema(tmp_path):
    writer = EpisodeRowsWriter(_meta(tmp_path, 100))
    first, second = writer.write(_columns(0, 5)), writer.write(_columns(5, 4))
    writer.close()
    assert first == {
        "data/chunk_index": 0,
        "data/file_index": 0,
        "dataset_from_index": 0,
        "dataset_to_index": 5,
    }
    assert second["dataset_from_index"] == 5 and second["dataset_to_index"] == 9
    table = pq.read_table(tmp_path / "data/chunk-000/file-000.parquet")
    assert b"huggingface" in table.schema.metadata
    assert table.column("index").to_pylist() == list(range(9))
    np.testing.assert_array_equal(
        np.asarray(table.column("observation.state").to_pylist()[5:]), _columns(5, 4)["observation.state"]
    )


def test_a_full_file_rolls_over_to_the_next_file_and_chunk(tmp_path):
    writer = EpisodeRowsWriter(_meta(tmp_path, 1e-6))
    placed = [writer.write(_columns(10 * i, 10)) for i in range(3)]
    writer.close()
    assert [(p["data/chunk_index"], p["data/file_index"]) for p in placed] == [(0, 0), (0, 1), (1, 0)]
    assert sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*.parquet")) == [
        "data/chunk-000/file-000.parquet",
        "data/chunk-000/file-001.parquet",
        "data/chunk-001/file-000.parquet",
    ]
