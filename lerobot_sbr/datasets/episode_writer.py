"""Writing generated episodes (per-feature arrays) as a new LeRobotDataset v3, frame by frame.

The one place where generated data goes through LeRobot's own writer (``LeRobotDataset.create``,
``add_frame``, ``save_episode``, ``finalize``): the toy-reach and MetaWorld generators and the test fixtures
use it. Staging and replacing a folder is :func:`lerobot_sbr.datasets.staging.staged_output`'s job::

    with staged_output(out, force) as stage:
        write_episodes(stage, repo_id, fps, features, episodes)
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

logger = logging.getLogger(__name__)

# LeRobot stores both as uint8 HWC frames (PNG files, then a video for "video").
_FRAME_DTYPES = ("image", "video")


class EpisodeArrays(NamedTuple):
    """One episode to write.

    Attributes:
        task: Natural-language task of every frame.
        arrays: Feature name -> array of shape (T, *shape); every feature of the dataset, the same T.
    """

    task: str
    arrays: Mapping[str, np.ndarray]


def episode_length(arrays: Mapping[str, np.ndarray]) -> int:
    """Frames in an episode (the common first dimension of its arrays).

    Raises:
        ValueError: The arrays have different lengths, or there are none.
    """
    lengths = {key: len(values) for key, values in arrays.items()}
    if len(set(lengths.values())) != 1:
        raise ValueError(f"An episode's arrays must have one length, got {lengths}.")
    return next(iter(lengths.values()))


def frame_value(value: Any, feature: Mapping[str, Any]) -> Any:
    """One frame's value of a feature in the type and shape ``add_frame`` checks.

    Args:
        value: The frame's entry of the feature's array.
        feature: The feature's spec (``dtype``, ``shape``).
    """
    dtype = feature["dtype"]
    if dtype == "string":
        return str(value)
    np_dtype = np.uint8 if dtype in _FRAME_DTYPES else dtype
    return np.asarray(value, dtype=np_dtype).reshape(feature["shape"])


def _add_episode(dataset: Any, features: Mapping[str, Mapping[str, Any]], episode: EpisodeArrays) -> int:
    """Adds every frame of ``episode`` to ``dataset`` and saves the episode; returns its length."""
    task, arrays = episode
    length = episode_length(arrays)
    for t in range(length):
        frame = {key: frame_value(values[t], features[key]) for key, values in arrays.items()}
        frame["task"] = task
        dataset.add_frame(frame)
    dataset.save_episode()
    return length


def write_episodes(
    root: str | Path,
    repo_id: str,
    fps: int,
    features: Mapping[str, Mapping[str, Any]],
    episodes: Iterable[EpisodeArrays | tuple[str, Mapping[str, np.ndarray]]],
) -> Path:
    """Creates a LeRobotDataset in ``root`` (which must not exist) and writes ``episodes`` in order.

    Videos are encoded when a feature has dtype ``video``. ``episodes`` is read lazily, one episode at a time,
    so a generator keeps only the episode being written in memory.

    Args:
        root: Dataset folder.
        repo_id: Repo id recorded in the dataset.
        fps: Frames per second.
        features: LeRobot feature spec (``dtype``, ``shape``, ``names`` per feature).
        episodes: ``(task, {feature: array (T, *shape)})`` per episode (:class:`EpisodeArrays`); camera
            arrays are HWC frames.

    Returns:
        ``root`` as a Path.
    """
    from lerobot.datasets import LeRobotDataset

    use_videos = any(ft["dtype"] == "video" for ft in features.values())
    dataset = LeRobotDataset.create(
        repo_id, fps=fps, features=dict(features), root=root, use_videos=use_videos
    )
    try:
        for index, episode in enumerate(episodes):
            length = _add_episode(dataset, features, episode)
            logger.debug("Saved episode %d of %s (%d frames)", index, repo_id, length)
    finally:
        dataset.finalize()
    _sort_stats_keys(Path(root))
    return Path(root)


def _sort_stats_keys(root: Path) -> None:
    """Rewrites ``meta/stats.json`` with sorted keys: LeRobot's key order follows ``PYTHONHASHSEED``, so two
    runs of the same generator would otherwise write the same values in different bytes."""
    from lerobot.datasets.utils import STATS_PATH

    path = root / STATS_PATH
    if path.exists():
        path.write_text(json.dumps(json.loads(path.read_text()), indent=4, sort_keys=True) + "\n")
