"""Writing the retrieval output as a new LeRobotDataset v3, atomically."""

from __future__ import annotations

import logging
import os
import shutil
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from lerobot_sbr.constants import SOURCE_EPISODE_KEY, SOURCE_FRAME_KEY, STEP_KEY, WEIGHT_KEY
from lerobot_sbr.datasets.camera_frames import decode_episode_frames
from lerobot_sbr.datasets.reading import DEFAULT_KEYS, SourceData
from lerobot_sbr.errors import SBRError

logger = logging.getLogger(__name__)

SBR_FEATURES = {
    WEIGHT_KEY: {"dtype": "float32", "shape": (1,), "names": None},
    STEP_KEY: {"dtype": "int64", "shape": (1,), "names": None},
    SOURCE_EPISODE_KEY: {"dtype": "int64", "shape": (1,), "names": None},
    SOURCE_FRAME_KEY: {"dtype": "int64", "shape": (1,), "names": None},
}


@dataclass
class OutputEpisode:
    """One episode of the output: a slice of a source episode with per-frame SBR labels.

    Attributes:
        source: The dataset the frames come from.
        source_name: ``"main"`` or ``"expert"`` (a separate expert dataset).
        source_episode: Episode index in ``source``.
        start: First source frame (inclusive).
        end: Last source frame (inclusive).
        steps: Retrieval step per frame (-1 expert, -2 context, k >= 0 retrieved at step k).
        weights: SBR weight per frame.
        kind: ``"expert"`` or ``"retrieved"``.
    """

    source: SourceData
    source_name: str
    source_episode: int
    start: int
    end: int
    steps: np.ndarray
    weights: np.ndarray
    kind: str

    @property
    def length(self) -> int:
        """Frames in the episode."""
        return self.end - self.start + 1


def output_features(source: SourceData) -> dict:
    """The source's user features (dtype, shape, names; videos included) plus the SBR columns."""
    features = {
        key: {"dtype": ft["dtype"], "shape": tuple(ft["shape"]), "names": ft.get("names")}
        for key, ft in source.dataset.meta.features.items()
        if key not in DEFAULT_KEYS
    }
    clash = sorted(set(features) & set(SBR_FEATURES))
    if clash:
        raise SBRError(
            f"The source dataset already has SBR columns {clash}: it looks like a retrieval output. "
            "Run retrieval on the original dataset instead."
        )
    return {**features, **SBR_FEATURES}


def _task_names(dataset) -> dict[int, str]:
    tasks = dataset.meta.tasks
    return {int(i): str(name) for name, i in zip(tasks.index, tasks["task_index"], strict=True)}


def _image_to_array(value) -> np.ndarray:
    return np.asarray(value.convert("RGB")) if hasattr(value, "convert") else np.asarray(value)


def write_episode(dataset_out, episode: OutputEpisode, features: dict, task_names: dict[int, str]) -> None:
    """Adds one output episode to ``dataset_out`` frame by frame and saves it."""
    source = episode.source
    first_row = source.row_of_episode_start[episode.source_episode]
    rows = slice(first_row + episode.start, first_row + episode.end + 1)
    hf = source.dataset.hf_dataset
    plain_keys = [k for k, ft in features.items() if k not in SBR_FEATURES and ft["dtype"] != "video"]
    columns = hf.with_format("numpy", columns=plain_keys + ["task_index"])[rows]
    videos = {
        key: decode_episode_frames(source.dataset, key, episode.source_episode, rows)
        for key, ft in features.items()
        if ft["dtype"] == "video"
    }
    for key, frames in videos.items():
        if len(frames) != episode.length:
            raise SBRError(
                f"Decoded {len(frames)} frames of {key} for episode {episode.source_episode} where "
                f"{episode.length} were expected; the video file may be corrupt."
            )
    task_index = np.asarray(columns["task_index"]).reshape(-1)
    for i in range(episode.length):
        frame: dict = {"task": task_names[int(task_index[i])]}
        for key in plain_keys:
            ft = features[key]
            value = columns[key][i]
            if ft["dtype"] == "image":
                frame[key] = _image_to_array(value)
            elif ft["dtype"] == "string":
                frame[key] = str(value)
            else:
                frame[key] = np.asarray(value, dtype=ft["dtype"]).reshape(ft["shape"])
        for key, frames in videos.items():
            frame[key] = frames[i]
        frame[WEIGHT_KEY] = np.array([episode.weights[i]], dtype=np.float32)
        frame[STEP_KEY] = np.array([episode.steps[i]], dtype=np.int64)
        frame[SOURCE_EPISODE_KEY] = np.array([episode.source_episode], dtype=np.int64)
        frame[SOURCE_FRAME_KEY] = np.array([episode.start + i], dtype=np.int64)
        dataset_out.add_frame(frame)
    dataset_out.save_episode()


def write_dataset(
    output_repo_id: str,
    root: Path,
    episodes: list[OutputEpisode],
    template: SourceData,
    progress: bool = True,
):
    """Creates the output LeRobotDataset in ``root`` (which must not exist) and writes every episode.

    Returns:
        The finalised dataset (write mode closed).
    """
    from lerobot.datasets import LeRobotDataset

    features = output_features(template)
    has_video = any(ft["dtype"] == "video" for ft in features.values())
    dataset_out = LeRobotDataset.create(
        repo_id=output_repo_id,
        fps=template.dataset.meta.fps,
        features=features,
        root=root,
        robot_type=template.dataset.meta.robot_type,
        use_videos=has_video,
    )
    task_names: dict[int, dict[int, str]] = {}
    for ep in episodes:
        task_names.setdefault(id(ep.source), _task_names(ep.source.dataset))
    try:
        for ep in tqdm(episodes, desc="Writing episodes", disable=not progress):
            write_episode(dataset_out, ep, features, task_names[id(ep.source)])
    finally:
        dataset_out.finalize()
    return dataset_out


def staging_dir(output_root: Path) -> Path:
    """A fresh folder name next to ``output_root`` to write into before moving it in place."""
    return output_root.parent / f".{output_root.name}.partial-{os.getpid()}"


@contextmanager
def atomic_output(output_root: Path, force: bool):
    """Yields a staging path; on success moves it to ``output_root`` (replacing it only with ``force``).

    On any error the staging folder is removed and ``output_root`` is left as it was.
    """
    output_root = Path(output_root)
    if output_root.exists() and not force:
        raise SBRError(
            f"Output folder {output_root} already exists; pass --force to replace it, or choose "
            "another --output-root."
        )
    output_root.parent.mkdir(parents=True, exist_ok=True)
    stage = staging_dir(output_root)
    if stage.exists():
        shutil.rmtree(stage)
    try:
        yield stage
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    old = output_root.parent / f".{output_root.name}.old-{os.getpid()}"
    if output_root.exists():
        os.replace(output_root, old)
    os.replace(stage, output_root)
    shutil.rmtree(old, ignore_errors=True)
