"""Expert-valued ``sbr.*`` columns for any LeRobotDataset, so that LeRobot's merge
(``lerobot-edit-dataset --operation.type merge``, ``dataset_tools.merge_datasets``) takes it together with a
retrieval output, whose features it must equal.

Every frame becomes an expert frame: ``sbr.weight`` 1, ``sbr.step`` -1, ``sbr.source_episode`` and
``sbr.source_frame`` its own episode and frame index, ``sbr.source_dataset`` 0. The copy is made by LeRobot's
``dataset_tools.add_features`` (videos and images copied as they are), written into a staging folder and moved
into place; ``meta/stats.json`` gets the new columns' stats.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from lerobot_sbr.constants import (
    EXPERT_STEP,
    SOURCE_DATASET_KEY,
    SOURCE_EPISODE_KEY,
    SOURCE_FRAME_KEY,
    STEP_KEY,
    WEIGHT_KEY,
)
from lerobot_sbr.datasets.reading import load_lerobot_dataset
from lerobot_sbr.datasets.staging import check_output_location, recover_leftovers, staged_output
from lerobot_sbr.datasets.writing import SBR_FEATURES
from lerobot_sbr.errors import DatasetFolderError, SBRError
from lerobot_sbr.retrieve.input_errors import output_flags
from lerobot_sbr.retrieve.input_folders import overlaps

logger = logging.getLogger(__name__)


def _frame_order_columns(root: Path) -> tuple[np.ndarray, np.ndarray]:
    """``episode_index`` and ``frame_index`` of every frame, in the order ``add_features`` reads the data
    files (sorted ``data/*/*.parquet``, rows in file order)."""
    files = sorted((root / "data").glob("*/*.parquet"))
    if not files:
        raise SBRError(f"{root / 'data'} holds no parquet files; is {root} a LeRobotDataset v3?")
    tables = [pq.read_table(f, columns=["episode_index", "frame_index"]) for f in files]
    episode = np.concatenate([t.column("episode_index").to_numpy() for t in tables]).astype(np.int64)
    frame = np.concatenate([t.column("frame_index").to_numpy() for t in tables]).astype(np.int64)
    return episode, frame


def expert_column_values(root: Path) -> dict[str, np.ndarray]:
    """The expert value of each ``sbr.*`` column for every frame of the dataset at ``root``, in file order."""
    episode, frame = _frame_order_columns(root)
    n = len(episode)
    return {
        WEIGHT_KEY: np.ones(n, np.float32),
        STEP_KEY: np.full(n, EXPERT_STEP, np.int64),
        SOURCE_EPISODE_KEY: episode,
        SOURCE_FRAME_KEY: frame,
        SOURCE_DATASET_KEY: np.zeros(n, np.int64),
    }


def _check_columns(dataset, root: Path) -> None:
    present = [k for k in SBR_FEATURES if k in dataset.meta.features]
    if len(present) == len(SBR_FEATURES):
        raise SBRError(
            f"{root} already has the sbr.* columns (it is a retrieval output or was given them); merge it "
            "as it is."
        )
    if present:
        raise SBRError(
            f"{root} has some of the sbr.* columns ({', '.join(present)}) but not all; remove them first "
            f"(lerobot-edit-dataset --operation.type remove_feature --operation.feature_names "
            f'"{present}"), then add all five.'
        )


def _add_stats(stage: Path, values: dict[str, np.ndarray]) -> None:
    """Adds the new columns' stats to ``meta/stats.json`` (LeRobot's ``add_features`` keeps only the old
    ones), so a merge aggregates them over every frame."""
    from lerobot.datasets.compute_stats import get_feature_stats
    from lerobot.datasets.io_utils import load_stats, write_stats

    stats = load_stats(stage) or {}
    for key, column in values.items():
        stats[key] = get_feature_stats(column.reshape(-1, 1), axis=0, keepdims=False)
    write_stats(stats, stage)


def add_sbr_columns(
    root: str | Path,
    out: str | Path,
    repo_id: str | None = None,
    output_repo_id: str | None = None,
    force: bool = False,
):
    """Writes a copy of the LeRobotDataset at ``root`` with expert-valued ``sbr.*`` columns to ``out``.

    Args:
        root: The dataset's folder.
        out: The new dataset's folder (new, or replaced with ``force``).
        repo_id: The dataset's repo id (default ``local/<folder name>``).
        output_repo_id: The new dataset's repo id (default ``<repo_id>_sbr_columns``).
        force: Replace an existing ``out``.

    Returns:
        The new dataset (a ``LeRobotDataset``).

    Raises:
        SBRError: ``root`` is not a dataset, already has (some of) the columns, or ``out`` overlaps it or
            cannot be written.
    """
    from lerobot.datasets import LeRobotDataset
    from lerobot.datasets.dataset_tools import add_features

    root, out = Path(root).expanduser().resolve(), Path(out).expanduser().resolve()
    repo_id = repo_id or f"local/{root.name}"
    output_repo_id = output_repo_id or f"{repo_id}_sbr_columns"
    if overlaps(root, out):
        raise SBRError(f"--out {out} is, holds or lies inside --root {root}; choose a folder outside it.")
    try:
        dataset = load_lerobot_dataset(repo_id, root)
    except DatasetFolderError as e:  # the I/O layer names no flag
        then = f" Then pass --root {e.use_instead}." if e.use_instead is not None else ""
        raise SBRError(f"--root: {e}{then}") from e
    _check_columns(dataset, root)
    recover_leftovers(out)
    with output_flags("--force", "--out"):
        created = check_output_location(out, force)
    values = expert_column_values(root)
    if len(values[WEIGHT_KEY]) != dataset.meta.total_frames:
        raise SBRError(
            f"{root}: its data files hold {len(values[WEIGHT_KEY])} frames, meta/info.json says "
            f"{dataset.meta.total_frames}; restore the dataset."
        )
    features = {key: (values[key], dict(SBR_FEATURES[key])) for key in SBR_FEATURES}
    with output_flags("--force", "--out"), staged_output(out, force, created) as stage:
        add_features(dataset, features, output_dir=stage, repo_id=output_repo_id)
        _add_stats(stage, values)
    logger.debug("Wrote %s with expert-valued sbr.* columns to %s", output_repo_id, out)
    return LeRobotDataset(output_repo_id, root=out)
