"""Reading LeRobotDatasets into arrays for the retrieval engine: :func:`load_lerobot_dataset` opens one (its
files checked first by :mod:`lerobot_sbr.datasets.integrity`), :func:`read_source` reads its states, actions
and episode layout into :class:`SourceData`. Choosing the expert episodes: :mod:`.expert_episodes`."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from lerobot.utils.constants import ACTION, DEFAULT_FEATURES, OBS_ENV_STATE, OBS_IMAGES, OBS_STATE

from lerobot_sbr.datasets.format_versions import hub_old_format_error
from lerobot_sbr.datasets.integrity import (
    NUMERIC_DTYPES,
    check_codebase_version,
    check_episode_metadata,
    check_local_layout,
    check_task_indices,
    find_corrupt_parquet,
    listed_episodes,
)
from lerobot_sbr.engine.standardize import check_finite
from lerobot_sbr.episode_ranges import expand_ranges, format_ranges, parse_ranges
from lerobot_sbr.errors import DatasetFolderError, FeatureNotFoundError, ParameterError, SBRError

logger = logging.getLogger(__name__)

IMAGE_PREFIX = OBS_IMAGES + "."
DEFAULT_KEYS = tuple(DEFAULT_FEATURES)  # the columns every LeRobotDataset has


@dataclass
class SourceData:
    """One LeRobotDataset read into per-frame arrays.

    Attributes:
        dataset: The loaded ``LeRobotDataset``.
        root: Its local folder.
        episode_index: Episode of every frame, shape (N,), in dataset row order.
        frame_index: Frame index within its episode, shape (N,).
        blocks: State blocks (name, (N, d) array): proprioception, environment state, then any camera blocks.
        actions: Actions, shape (N, A).
        episode_lengths: Frames per episode.
        episode_tasks: Task strings of each episode.
        row_of_episode_start: Dataset row of the first frame of each episode.
        key_map: The output's key -> this dataset's, for features named differently (a feature or camera
            map).
        features: This dataset's user features under the output's names (empty: its own).
    """

    dataset: object
    root: Path
    episode_index: np.ndarray
    frame_index: np.ndarray
    blocks: list[tuple[str, np.ndarray]]
    actions: np.ndarray
    episode_lengths: dict[int, int]
    episode_tasks: dict[int, list[str]]
    row_of_episode_start: dict[int, int] = field(default_factory=dict)
    key_map: dict[str, str] = field(default_factory=dict)
    features: dict = field(default_factory=dict)

    def source_key(self, key: str) -> str:
        """This dataset's name for the output's feature ``key``."""
        return self.key_map.get(key, key)

    @property
    def output_features(self) -> dict:
        """The user features (LeRobot's default columns left out) under the output's names."""
        if self.features:
            return self.features
        return {k: v for k, v in self.dataset.meta.features.items() if k not in DEFAULT_KEYS}

    @property
    def states(self) -> np.ndarray:
        """All state blocks concatenated, shape (N, sum of block widths)."""
        return np.concatenate([b for _, b in self.blocks], axis=1).astype(np.float64)

    @property
    def block_dims(self) -> list[int]:
        """Width of each state block."""
        return [b.shape[1] for _, b in self.blocks]

    @property
    def episodes(self) -> list[int]:
        """Episode indices present, sorted."""
        return sorted(self.episode_lengths)


def load_lerobot_dataset(
    repo_id: str,
    root: str | Path | None = None,
    revision: str | None = None,
    exclude_episodes: str | None = None,
):
    """Opens a LeRobotDataset (local with ``root``, the hub otherwise) with clear errors for bad input.

    Args:
        repo_id: Dataset repo id.
        root: Local folder, or None for the hub / HF cache.
        revision: Hub revision.
        exclude_episodes: Episodes to leave out (e.g. ``"12,40-45"``): LeRobot opens the others only, and
            their files need not exist.

    Raises:
        DatasetFolderError: ``root`` is not a readable LeRobotDataset v3.0 (or, without ``root``, the hub
            dataset cannot be loaded); :class:`~lerobot_sbr.errors.MissingFilesError` for episodes' files.
        ParameterError: ``exclude_episodes`` (the parameter) is malformed, names episodes the dataset lacks or
            leaves none. The command layer words both with the flag that gave the value.
    """
    from lerobot.datasets import LeRobotDataset
    from lerobot.datasets.utils import BackwardCompatibilityError

    ranges = _exclude_ranges(exclude_episodes) if exclude_episodes else None
    episodes = None
    if root is not None:
        root = Path(root)
        if not root.exists():
            raise DatasetFolderError(
                root, f"Dataset folder {root} does not exist; check it (or leave it out to use the hub)."
            )
        check_codebase_version(root, repo_id)
        exclude = set(expand_ranges(ranges, listed_episodes(root))) if ranges else set()
        listed = check_local_layout(root, exclude)
        episodes = kept_episodes(listed, exclude) if ranges else None
    elif ranges:
        from lerobot.datasets import LeRobotDatasetMetadata

        meta = LeRobotDatasetMetadata(repo_id, revision=revision)
        listed = {int(e) for e in meta.episodes["episode_index"]}
        episodes = kept_episodes(listed, set(expand_ranges(ranges, listed)))
    try:
        dataset = LeRobotDataset(repo_id, root=root, revision=revision, episodes=episodes)
    except SBRError:
        raise
    except BackwardCompatibilityError as e:  # a hub dataset of format v2.1
        raise hub_old_format_error(repo_id) from e
    except Exception as e:  # LeRobot raises many kinds here: hub errors, version errors, parquet errors
        corrupt = find_corrupt_parquet(root) if root is not None else None
        if corrupt is not None:
            raise SBRError(
                f"Dataset file {corrupt[0]} is corrupt ({corrupt[1]}). Restore or re-download the dataset "
                "(or re-record the affected episodes)."
            ) from e
        if root is not None:
            raise DatasetFolderError(
                root,
                f"LeRobot could not open the local dataset at {root} ({type(e).__name__}: {e}); a file it "
                "needs is missing, unreadable or inconsistent. Check the folder, or restore the dataset.",
            ) from e
        raise DatasetFolderError(
            None,
            f"Could not load the LeRobotDataset from the hub repo {repo_id}: {type(e).__name__}: {e}. "
            "Check the repo id; offline, pass the local dataset folder.",
        ) from e
    check_codebase_version(Path(dataset.root))
    return dataset


def _exclude_ranges(text: str) -> list[tuple[int, int]]:
    """The ranges of an ``exclude_episodes`` list, a malformed one as a :class:`ParameterError`."""
    try:
        return parse_ranges(text, "episode list")
    except SBRError as e:
        raise ParameterError("exclude_episodes", str(e)) from e


def kept_episodes(listed: set[int], exclude: set[int]) -> list[int]:
    """The listed episodes less ``exclude``, checked: every excluded episode exists, one is left.

    Raises:
        ParameterError: For ``exclude_episodes``.
    """
    unknown = sorted(exclude - listed)
    if unknown:
        raise ParameterError(
            "exclude_episodes",
            f"names episode(s) {format_ranges(unknown[:20])} that the dataset does not have; it has episodes "
            f"{format_ranges(listed)}.",
        )
    kept = sorted(listed - exclude)
    if not kept:
        raise ParameterError("exclude_episodes", "leaves no episode of the dataset; leave some in.")
    return kept


def column(hf_dataset, key: str, n: int) -> np.ndarray:
    values = hf_dataset.with_format("numpy", columns=[key])[:][key]
    return np.asarray(values).reshape(n, -1)


def _candidates(features: dict, feature: str) -> list[str]:
    """The numeric features that could be ``feature`` under another name, likeliest first."""
    numeric = [
        k
        for k, ft in features.items()
        if k not in DEFAULT_KEYS and ft.get("dtype") in NUMERIC_DTYPES and int(np.prod(ft["shape"])) > 1
    ]
    if feature == ACTION:
        return sorted((k for k in numeric if "action" in k), key=len)
    words = ("state", "joint", "position", "qpos", "proprio")
    observed = [k for k in numeric if k.startswith("observation.") and k != OBS_ENV_STATE]
    return sorted(observed, key=lambda k: (not any(w in k for w in words), len(k)))


def read_source(dataset, key_map: dict[str, str] | None = None, features: dict | None = None) -> SourceData:
    """Reads the state blocks, actions and episode layout of a loaded LeRobotDataset.

    State = ``observation.state`` plus ``observation.environment_state`` when present; camera blocks are
    added by the caller (:mod:`lerobot_sbr.datasets.camera_features`).

    Args:
        dataset: The loaded ``LeRobotDataset``.
        key_map: The output's key -> the dataset's, for features stored under other names.
        features: The dataset's user features under the output's names (None: its own).

    Raises:
        FeatureNotFoundError: The dataset has no state or action (under the name ``key_map`` gives).
    """
    key_map = key_map or {}
    own = dataset.meta.features
    for key in (OBS_STATE, ACTION):
        name = key_map.get(key, key)
        if name not in own:
            raise FeatureNotFoundError(
                key,
                _candidates(own, key),
                f"Dataset {dataset.repo_id} has no '{name}' feature (it has "
                f"{sorted(k for k in own if k not in DEFAULT_KEYS)}); SBR needs proprioceptive states and "
                f"actions. If they are stored under another name, map that name to {key}.",
            )
    hf = dataset.hf_dataset
    n = len(hf)
    if n == 0:
        raise SBRError(f"Dataset {dataset.repo_id} has no frames.")
    episode_index = column(hf, "episode_index", n)[:, 0].astype(np.int64)
    frame_index = column(hf, "frame_index", n)[:, 0].astype(np.int64)
    order_ok = np.all(
        (episode_index[1:] > episode_index[:-1])
        | ((episode_index[1:] == episode_index[:-1]) & (frame_index[1:] == frame_index[:-1] + 1))
    )
    if not order_ok:
        raise SBRError(
            f"Dataset {dataset.repo_id}: frames are not stored episode by episode in time order; "
            "the data files look corrupt."
        )
    blocks = [(OBS_STATE, column(hf, key_map.get(OBS_STATE, OBS_STATE), n).astype(np.float64))]
    if key_map.get(OBS_ENV_STATE, OBS_ENV_STATE) in own:
        blocks.append(
            (OBS_ENV_STATE, column(hf, key_map.get(OBS_ENV_STATE, OBS_ENV_STATE), n).astype(np.float64))
        )
    actions = column(hf, key_map.get(ACTION, ACTION), n).astype(np.float64)
    lengths: dict[int, int] = {}
    starts: dict[int, int] = {}
    uniq, first, counts = np.unique(episode_index, return_index=True, return_counts=True)
    for ep, row, count in zip(uniq.tolist(), first.tolist(), counts.tolist(), strict=True):
        lengths[ep] = count
        starts[ep] = row
    check_episode_metadata(dataset, lengths, starts)
    check_task_indices(dataset, column(hf, "task_index", n)[:, 0].astype(np.int64))
    tasks = {int(ep["episode_index"]): list(ep["tasks"]) for ep in dataset.meta.episodes}
    source = SourceData(
        dataset,
        Path(dataset.root),
        episode_index,
        frame_index,
        blocks,
        actions,
        lengths,
        tasks,
        starts,
        key_map=dict(key_map),
        features=dict(features or {}),
    )
    for name, values in source.blocks + [("action", actions)]:
        try:
            check_finite(name, values, episode_index, frame_index)
        except SBRError as e:
            raise SBRError(f"Dataset {dataset.repo_id} at {dataset.root}: {e}") from e
    return source
