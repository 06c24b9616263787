"""Writing an output episode's non-video columns to the dataset's ``data/`` parquet files, as LeRobot does.

LeRobot's ``DatasetWriter._save_episode_data`` goes through ``datasets.Dataset.from_dict`` and
``embed_images`` for every episode (about 0.15 s each: fingerprinting and a ``map``), which dominates the cost
of an output made of ranges of the source videos. :class:`EpisodeRowsWriter` writes the same rows with the
same schema (LeRobot's ``get_hf_features_from_features``, Hugging Face metadata included), the same
compression and the same file layout (a new file once ``data_files_size_in_mb`` would be passed), straight
from the arrays. Features it cannot build arrow arrays for directly (e.g. images) are not its job: the caller
re-encodes such datasets through LeRobot's writer.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

logger = logging.getLogger(__name__)


def _arrow_column(values, field: pa.Field) -> pa.Array:
    """``values`` (an array of shape (T, ...) or a list of strings) as an arrow array of ``field``'s type."""
    kind = field.type
    if isinstance(values, np.ndarray) and pa.types.is_fixed_size_list(kind) and values.ndim == 2:
        flat = pa.array(np.ascontiguousarray(values).reshape(-1), type=kind.value_type)
        return pa.FixedSizeListArray.from_arrays(flat, type=kind)
    if isinstance(values, np.ndarray) and values.ndim == 1:
        return pa.array(values, type=kind)
    rows = values.tolist() if isinstance(values, np.ndarray) else list(values)
    return pa.array(rows, type=kind)


class EpisodeRowsWriter:
    """Appends episodes' rows to ``data/chunk-XXX/file-YYY.parquet`` of a dataset being written.

    Args:
        meta: The output's ``LeRobotDatasetMetadata`` (features, ``data_path``, chunk and file sizes).
    """

    def __init__(self, meta) -> None:
        from lerobot.datasets.feature_utils import get_hf_features_from_features

        self.meta = meta
        self.schema = get_hf_features_from_features(meta.features).arrow_schema
        self._writer: pq.ParquetWriter | None = None
        self._chunk, self._file = 0, 0
        self._frames_in_file = 0
        self._next_index = 0

    @property
    def _path(self) -> Path:
        return Path(self.meta.root) / self.meta.data_path.format(
            chunk_index=self._chunk, file_index=self._file
        )

    def _roll_if_full(self, frames: int) -> None:
        """Closes the current file when ``frames`` more would take it past ``data_files_size_in_mb``."""
        from lerobot.datasets.utils import update_chunk_file_indices

        if self._writer is None or self._frames_in_file == 0:
            return
        size_mb = self._path.stat().st_size / 1024**2
        per_frame = size_mb / self._frames_in_file
        if size_mb + per_frame * frames >= self.meta.data_files_size_in_mb:
            self.close()
            self._chunk, self._file = update_chunk_file_indices(
                self._chunk, self._file, self.meta.chunks_size
            )
            self._frames_in_file = 0

    def write(self, columns: dict) -> dict:
        """Writes one episode's rows (every non-video feature, LeRobot's index columns included).

        Returns:
            The episode's ``data/chunk_index``, ``data/file_index``, ``dataset_from_index`` and
            ``dataset_to_index``, as ``meta/episodes`` holds them.
        """
        n = len(columns["index"])
        self._roll_if_full(n)
        arrays = [_arrow_column(columns[f.name], f) for f in self.schema]
        table = pa.Table.from_arrays(arrays, schema=self.schema)
        if self._writer is None:
            self._path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = pq.ParquetWriter(
                self._path, schema=self.schema, compression="snappy", use_dictionary=True
            )
        self._writer.write_table(table)
        start = self._next_index
        self._next_index += n
        self._frames_in_file += n
        return {
            "data/chunk_index": self._chunk,
            "data/file_index": self._file,
            "dataset_from_index": start,
            "dataset_to_index": start + n,
        }

    def close(self) -> None:
        """Closes the open file (writes its footer); idempotent."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None
