"""Reading LeRobotDatasets into arrays for the retrieval engine, and choosing the expert episodes."""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from lerobot.utils.constants import ACTION, DEFAULT_FEATURES, OBS_ENV_STATE, OBS_IMAGES, OBS_STATE

from lerobot_sbr.engine.standardize import check_finite
from lerobot_sbr.episode_ranges import expand_ranges, parse_ranges
from lerobot_sbr.errors import SBRError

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


def _check_codebase_version(root: Path, flag: str = "--root") -> None:
    """Raises :class:`SBRError` unless ``root`` holds a LeRobotDataset of format v3.

    Not LeRobot's ``check_version_compatibility``: it lets newer major versions through, only warns on older
    minor ones, and raises ``NotImplementedError`` for formats before v2.1.
    """
    info_path = root / "meta" / "info.json"
    if not info_path.exists():
        raise SBRError(
            f"{root} is not a LeRobotDataset: {info_path} is missing. Pass the dataset folder as {flag}."
        )
    try:
        version = json.loads(info_path.read_text())["codebase_version"]
    except (json.JSONDecodeError, KeyError) as e:
        raise SBRError(f"{info_path} is corrupt ({e}); re-download or restore the dataset.") from e
    if not str(version).startswith("v3"):
        raise SBRError(
            f"{root} is a LeRobotDataset {version}; lerobot-sbr reads format v3 only. Convert it with "
            "`python -m lerobot.scripts.convert_dataset_v21_to_v30 --repo-id=...` first."
        )


def find_corrupt_parquet(root: Path) -> tuple[Path, str] | None:
    """The first parquet file under ``root`` whose footer or row groups cannot be read, with the reason."""
    import pyarrow.parquet as pq

    for path in sorted(root.rglob("*.parquet")):
        try:
            pq.read_table(path)
        except Exception as e:  # pyarrow raises ArrowInvalid, OSError, ... for damaged files
            return path, f"{type(e).__name__}: {e}"
    return None


def load_lerobot_dataset(
    repo_id: str, root: str | Path | None = None, revision: str | None = None, flag: str = "--root"
):
    """Opens a LeRobotDataset (local with ``root``, the hub otherwise) with clear errors for bad input.

    Args:
        repo_id: Dataset repo id.
        root: Local folder, or None for the hub / HF cache.
        revision: Hub revision.
        flag: The command-line flag that gave ``root``, for messages.
    """
    from lerobot.datasets import LeRobotDataset

    if root is not None:
        root = Path(root)
        if not root.exists():
            raise SBRError(f"Dataset folder {root} does not exist; check {flag} (or drop it to use the hub).")
        _check_codebase_version(root, flag)
    try:
        dataset = LeRobotDataset(repo_id, root=root, revision=revision)
    except SBRError:
        raise
    except Exception as e:  # LeRobot raises many kinds here: hub errors, version errors, parquet errors
        corrupt = find_corrupt_parquet(root) if root is not None else None
        if corrupt is not None:
            raise SBRError(
                f"Dataset file {corrupt[0]} is corrupt ({corrupt[1]}). Restore or re-download the dataset "
                "(or re-record the affected episodes)."
            ) from e
        where = f"folder {root}" if root else f"the hub repo {repo_id}"
        raise SBRError(
            f"Could not load the LeRobotDataset from {where}: {type(e).__name__}: {e}. "
            f"Check the repo id and {flag}; offline, pass the local dataset folder with {flag}."
        ) from e
    _check_codebase_version(Path(dataset.root), flag)
    return dataset


def _column(hf_dataset, key: str, n: int) -> np.ndarray:
    values = hf_dataset.with_format("numpy", columns=[key])[:][key]
    return np.asarray(values).reshape(n, -1)


def read_source(dataset) -> SourceData:
    """Reads the state blocks, actions and episode layout of a loaded LeRobotDataset.

    State = ``observation.state`` plus ``observation.environment_state`` when present; camera blocks are
    added by the caller (:mod:`lerobot_sbr.datasets.camera_features`).
    """
    features = dataset.meta.features
    for key, flag in ((OBS_STATE, "observation.state"), (ACTION, "action")):
        if key not in features:
            raise SBRError(
                f"Dataset {dataset.repo_id} has no '{flag}' feature (it has {sorted(features)}); SBR needs "
                "proprioceptive states and actions. Re-record with them, or rename the feature with "
                "lerobot.datasets.modify_features."
            )
    hf = dataset.hf_dataset
    n = len(hf)
    if n == 0:
        raise SBRError(f"Dataset {dataset.repo_id} has no frames.")
    episode_index = _column(hf, "episode_index", n)[:, 0].astype(np.int64)
    frame_index = _column(hf, "frame_index", n)[:, 0].astype(np.int64)
    order_ok = np.all(
        (episode_index[1:] > episode_index[:-1])
        | ((episode_index[1:] == episode_index[:-1]) & (frame_index[1:] == frame_index[:-1] + 1))
    )
    if not order_ok:
        raise SBRError(
            f"Dataset {dataset.repo_id}: frames are not stored episode by episode in time order; "
            "the data files look corrupt."
        )
    blocks = [(OBS_STATE, _column(hf, OBS_STATE, n).astype(np.float64))]
    if OBS_ENV_STATE in features:
        blocks.append((OBS_ENV_STATE, _column(hf, OBS_ENV_STATE, n).astype(np.float64)))
    actions = _column(hf, ACTION, n).astype(np.float64)
    lengths: dict[int, int] = {}
    starts: dict[int, int] = {}
    uniq, first, counts = np.unique(episode_index, return_index=True, return_counts=True)
    for ep, row, count in zip(uniq.tolist(), first.tolist(), counts.tolist(), strict=True):
        lengths[ep] = count
        starts[ep] = row
    tasks = {int(ep["episode_index"]): list(ep["tasks"]) for ep in dataset.meta.episodes}
    source = SourceData(
        dataset, Path(dataset.root), episode_index, frame_index, blocks, actions, lengths, tasks, starts
    )
    for name, values in source.blocks + [("action", actions)]:
        check_finite(name, values, episode_index, frame_index)
    return source


def parse_episode_list(text: str, available: set[int] | None = None) -> list[int]:
    """Parses ``--expert-episodes`` (``"0-19,25"``) into sorted indices.

    Args:
        text: The list.
        available: The dataset's episodes; a huge range is clipped to them before it is expanded.
    """
    return expand_ranges(parse_ranges(text, "episode list (--expert-episodes)"), available)


def select_expert_episodes(
    source: SourceData,
    episodes: str | None = None,
    task: str | None = None,
    success_key: str | None = None,
) -> list[int]:
    """Returns the expert episodes of ``source`` chosen by exactly one rule (an expert dataset is handled
    by the caller)."""
    chosen = [x is not None for x in (episodes, task, success_key)]
    if sum(chosen) != 1:
        raise SBRError(
            "Choose the expert episodes with exactly one of --expert-episodes, --expert-task, "
            "--expert-repo-id or --expert-success-key."
        )
    available = set(source.episodes)
    if episodes is not None:
        selected = parse_episode_list(episodes, available)
        unknown = [e for e in selected if e not in available]
        if unknown:
            raise SBRError(
                f"--expert-episodes names episode(s) {unknown[:10]} that the dataset does not have; it has "
                f"episodes {min(available)}-{max(available)} ({len(available)} in all)."
            )
        return selected
    if task is not None:
        selected = [ep for ep in source.episodes if task in source.episode_tasks.get(ep, [])]
        if not selected:
            all_tasks = sorted({t for ts in source.episode_tasks.values() for t in ts})
            raise SBRError(f"No episode has the task {task!r}; the dataset's tasks are {all_tasks[:20]}.")
        return selected
    features = source.dataset.meta.features
    if success_key not in features:
        raise SBRError(
            f"--expert-success-key {success_key!r} is not a feature of the dataset; it has "
            f"{sorted(k for k in features if k not in DEFAULT_KEYS)}."
        )
    n = len(source.episode_index)
    values = _column(source.dataset.hf_dataset, success_key, n)[:, 0]
    selected = []
    for ep in source.episodes:
        last_row = source.row_of_episode_start[ep] + source.episode_lengths[ep] - 1
        if bool(values[last_row]):
            selected.append(ep)
    if not selected:
        raise SBRError(
            f"No episode ends with a true {success_key!r}, so no expert episode was selected. Pick "
            "the experts with --expert-episodes or --expert-task instead."
        )
    return selected


def _user_features(features: dict) -> dict:
    """The features of a dataset other than the columns every LeRobotDataset has."""
    return {k: v for k, v in features.items() if k not in DEFAULT_KEYS}


def _differing_fields(a: dict, b: dict) -> str:
    """The fields in which two entries of one feature differ, comma-separated (e.g. ``shape, names``)."""
    fields = [f for f in sorted(set(a) | set(b)) if a.get(f) != b.get(f)]
    return ", ".join(fields)


def check_same_features(main, expert) -> None:
    """Raises :class:`SBRError` when an expert dataset's features or fps differ from the main dataset's.

    The features must be equal as LeRobot's ``features_equal_for_merge`` sees them (dtype, shape, names
    and video info, video-encoder settings aside), the columns every dataset has left out.
    """
    from lerobot.datasets.feature_utils import features_equal_for_merge

    a, b = _user_features(main.meta.features), _user_features(expert.meta.features)
    if not features_equal_for_merge(a, b):
        only_main = sorted(set(a) - set(b))
        only_expert = sorted(set(b) - set(a))
        differ = [
            f"{k} ({_differing_fields(a[k], b[k])})"
            for k in sorted(set(a) & set(b))
            if not features_equal_for_merge({k: a[k]}, {k: b[k]})
        ]
        raise SBRError(
            "The expert dataset's features differ from the main dataset's: "
            f"only in main {only_main}, only in expert {only_expert}, different {differ}. "
            "Both datasets must be recorded with the same robot and cameras."
        )
    if main.meta.fps != expert.meta.fps:
        raise SBRError(
            f"The expert dataset runs at {expert.meta.fps} fps and the main one at {main.meta.fps} fps; "
            "resample one of them so both have the same fps."
        )
