"""Reading the per-frame SBR weight column of a LeRobotDataset v3, for lookup by global frame index.

LeRobot's preprocessor drops batch keys it does not know (such as ``sbr.weight``) but keeps ``index``, the
global frame index. The policy therefore reads the weight column once, when it is built for training, and
looks the weights of a batch up by ``batch["index"]``.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

logger = logging.getLogger(__name__)


def _flat_values(column: pa.ChunkedArray) -> np.ndarray:
    """A scalar column, or a one-element list column, as a 1-D float64 array."""
    if pa.types.is_list(column.type) or pa.types.is_fixed_size_list(column.type):
        lengths = pc.list_value_length(column).to_numpy(zero_copy_only=False)
        if not np.all(lengths == 1):
            raise ValueError("holds lists of more than one value per frame")
        column = pc.list_flatten(column)
    return np.asarray(column.to_numpy(zero_copy_only=False), dtype=np.float64)


def read_sbr_weights(root: str | Path, key: str) -> np.ndarray:
    """Reads the weight column ``key`` of the dataset at ``root`` into a dense array indexed by ``index``.

    Args:
        root: Root of a LeRobotDataset v3 (the folder holding ``meta/`` and ``data/``).
        key: The weight column, e.g. ``sbr.weight``.

    Returns:
        float32 array of length ``max(index) + 1``; entry ``i`` is the weight of the frame whose global
        ``index`` is ``i`` (NaN for indices absent from the files).

    Raises:
        FileNotFoundError: When the dataset has no parquet data files.
        ValueError: When a file lacks the column, or a weight is negative, NaN or infinite.
    """
    root = Path(root)
    files = sorted((root / "data").glob("*/*.parquet"))
    if not files:
        raise FileNotFoundError(
            f"No data files under {root / 'data'} to read the '{key}' column from. Download the dataset "
            "(it must be a local LeRobotDataset v3), or train unweighted with --policy.use_sbr_weights=false."
        )
    indices, values = [], []
    for path in files:
        schema = pq.read_schema(path)
        if key not in schema.names or "index" not in schema.names:
            raise ValueError(
                f"{path} has no '{key}' (or 'index') column. Point --policy.sbr_weights_root at a retrieval "
                "output of `lerobot-sbr retrieve`, or train unweighted with --policy.use_sbr_weights=false."
            )
        table = pq.read_table(path, columns=["index", key])
        try:
            values.append(_flat_values(table.column(key)))
        except ValueError as e:
            raise ValueError(f"Column '{key}' of {path} {e}; it must hold one weight per frame.") from e
        indices.append(np.asarray(table.column("index").to_numpy(), dtype=np.int64))
    index = np.concatenate(indices)
    weight = np.concatenate(values)
    bad = ~np.isfinite(weight) | (weight < 0)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"Column '{key}' of {root} has {int(bad.sum())} negative or non-finite weight(s), e.g. "
            f"{weight[first]} at frame index {int(index[first])}. SBR weights must be finite and >= 0."
        )
    if index.size and index.min() < 0:
        raise ValueError(f"{root} has negative frame indices; the dataset is corrupt.")
    dense = np.full(int(index.max()) + 1 if index.size else 0, np.nan, dtype=np.float32)
    dense[index] = weight.astype(np.float32)
    logger.info(
        "SBR weights from %s: %d frames, %d with weight > 0, mean weight %.3f.",
        root,
        weight.size,
        int((weight > 0).sum()),
        float(weight.mean()) if weight.size else float("nan"),
    )
    return dense
