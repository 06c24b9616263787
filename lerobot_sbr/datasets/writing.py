"""Writing the retrieval output as a new LeRobotDataset v3, atomically.

Every output episode is a contiguous range of one source episode and every output frame an unchanged source
frame, so by default nothing is decoded: the non-video columns (user features, the ``sbr.*`` labels and
LeRobot's index columns) are written with LeRobot's parquet writer and metadata, and each episode's camera
frames are a range of (a hard link to, or a copy of) the source's video file
(:mod:`lerobot_sbr.datasets.video_ranges`). ``write_dataset(..., reencode=True)`` sends every frame
through LeRobot's ``add_frame`` instead, decoding the source chunk by chunk.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from lerobot_sbr.constants import (
    SOURCE_DATASET_KEY,
    SOURCE_EPISODE_KEY,
    SOURCE_FRAME_KEY,
    STEP_KEY,
    WEIGHT_KEY,
)
from lerobot_sbr.datasets.camera_frames import decode_episode_frames
from lerobot_sbr.datasets.data_rows import EpisodeRowsWriter
from lerobot_sbr.datasets.reading import DEFAULT_KEYS, SourceData
from lerobot_sbr.datasets.video_ranges import SourceVideos, VideoRangeLinker
from lerobot_sbr.errors import SBRError

logger = logging.getLogger(__name__)

DEFAULT_CHUNK_FRAMES = 128  # frames decoded at once on the re-encoding path
# The info.json entries of a camera that must agree between sources for them to share the output's entry.
_VIDEO_INFO_KEYS = ("video.codec", "video.pix_fmt", "video.height", "video.width", "video.fps")

SBR_FEATURES = {
    WEIGHT_KEY: {"dtype": "float32", "shape": (1,), "names": None},
    STEP_KEY: {"dtype": "int64", "shape": (1,), "names": None},
    SOURCE_EPISODE_KEY: {"dtype": "int64", "shape": (1,), "names": None},
    SOURCE_FRAME_KEY: {"dtype": "int64", "shape": (1,), "names": None},
    SOURCE_DATASET_KEY: {"dtype": "int64", "shape": (1,), "names": None},
}


@dataclass
class OutputEpisode:
    """One episode of the output: a slice of a source episode with per-frame SBR labels.

    Attributes:
        source: The dataset the frames come from.
        source_name: ``"main"``, ``"expert"`` (a separate expert dataset) or a prior's name (``"p1"``...).
        source_episode: Episode index in ``source``.
        start: First source frame (inclusive).
        end: Last source frame (inclusive).
        steps: Retrieval step per frame (-1 expert, -2 context, k >= 0 retrieved at step k).
        weights: SBR weight per frame.
        kind: ``"expert"`` or ``"retrieved"``.
        source_index: The index of ``source`` in the report's ``sources`` (``sbr.source_dataset``).
    """

    source: SourceData
    source_name: str
    source_episode: int
    start: int
    end: int
    steps: np.ndarray
    weights: np.ndarray
    kind: str
    source_index: int = 0

    @property
    def length(self) -> int:
        """Frames in the episode."""
        return self.end - self.start + 1


def output_features(source: SourceData) -> dict:
    """The source's user features (dtype, shape, names; videos included) under the output's names
    (:attr:`SourceData.output_features`), plus the SBR columns."""
    features = {
        key: {"dtype": ft["dtype"], "shape": tuple(ft["shape"]), "names": ft.get("names")}
        for key, ft in source.output_features.items()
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


def _episode_rows(episode: OutputEpisode) -> slice:
    """Rows of the source dataset that ``episode`` is made of."""
    first_row = episode.source.row_of_episode_start[episode.source_episode]
    return slice(first_row + episode.start, first_row + episode.end + 1)


def _sbr_columns(episode: OutputEpisode) -> dict[str, np.ndarray]:
    """The SBR columns of ``episode``, shape (T,) each."""
    n = episode.length
    return {
        WEIGHT_KEY: np.asarray(episode.weights, dtype=np.float32).reshape(n),
        STEP_KEY: np.asarray(episode.steps, dtype=np.int64).reshape(n),
        SOURCE_EPISODE_KEY: np.full(n, episode.source_episode, dtype=np.int64),
        SOURCE_FRAME_KEY: np.arange(episode.start, episode.end + 1, dtype=np.int64),
        SOURCE_DATASET_KEY: np.full(n, episode.source_index, dtype=np.int64),
    }


def with_source_stats(own: dict, source: dict | None, key_map: dict[str, str] | None = None) -> dict:
    """``own`` with the observation and action stats of ``source`` wherever both have the feature with the
    same shape (``--normalization-stats source``); every other key (``sbr.*``, indices) keeps its own.
    ``key_map`` (output key -> the source's) names the source's stats as the output does."""
    from lerobot.utils.constants import ACTION, OBS_PREFIX

    merged = dict(own)
    own_to_output = {v: k for k, v in (key_map or {}).items()}
    for name, stats in (source or {}).items():
        key = own_to_output.get(name, name)
        if not (key == ACTION or key.startswith(OBS_PREFIX)) or key not in own:
            continue
        if np.shape(stats.get("mean")) == np.shape(own[key].get("mean")):
            merged[key] = stats
    return merged


def write_sorted_stats(root: Path, stats: dict | None) -> None:
    """Writes ``meta/stats.json`` with sorted keys, so that two runs write the same bytes.

    LeRobot's ``write_stats`` keeps the insertion order of the aggregated stats, which varies between
    processes (it goes through sets of keys).
    """
    from lerobot.datasets.io_utils import serialize_dict
    from lerobot.datasets.utils import STATS_PATH

    if stats is None:
        return
    path = Path(root) / STATS_PATH
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(serialize_dict(stats), indent=4, sort_keys=True) + "\n")


# ------------------------------------------------------------------------------------------------------
# Re-encoding path: every frame through LeRobot's add_frame / save_episode (decoded chunk by chunk).
# ------------------------------------------------------------------------------------------------------


def _plain_value(value, ft: dict):
    if ft["dtype"] == "image":
        return _image_to_array(value)
    if ft["dtype"] == "string":
        return str(value)
    return np.asarray(value, dtype=ft["dtype"]).reshape(ft["shape"])


def write_episode(
    dataset_out,
    episode: OutputEpisode,
    features: dict,
    task_names: dict[int, str],
    chunk_frames: int = DEFAULT_CHUNK_FRAMES,
) -> None:
    """Adds one output episode to ``dataset_out`` frame by frame (re-encoding its videos) and saves it.

    The source frames are decoded ``chunk_frames`` at a time, so memory is bounded by a chunk whatever the
    episode's length (LeRobot's writer keeps the frames as image files on disk until it encodes them).
    """
    source = episode.source
    rows = _episode_rows(episode)
    hf = source.dataset.hf_dataset
    plain_keys = [k for k, ft in features.items() if k not in SBR_FEATURES and ft["dtype"] != "video"]
    video_keys = [k for k, ft in features.items() if ft["dtype"] == "video"]
    sbr = _sbr_columns(episode)
    for lo in range(rows.start, rows.stop, chunk_frames):
        chunk = slice(lo, min(rows.stop, lo + chunk_frames))
        n = chunk.stop - chunk.start
        own = {k: source.source_key(k) for k in plain_keys}
        columns = hf.with_format("numpy", columns=[*own.values(), "task_index"])[chunk]
        videos = {
            key: _decode_chunk(source, source.source_key(key), episode.source_episode, chunk)
            for key in video_keys
        }
        task_index = np.asarray(columns["task_index"]).reshape(-1)
        for j in range(n):
            i = chunk.start - rows.start + j
            frame: dict = {"task": task_names[int(task_index[j])]}
            for key in plain_keys:
                frame[key] = _plain_value(columns[own[key]][j], features[key])
            for key, frames in videos.items():
                frame[key] = frames[j]
            for key, values in sbr.items():
                frame[key] = values[i : i + 1]
            dataset_out.add_frame(frame)
    dataset_out.save_episode()


def _decode_chunk(source: SourceData, key: str, episode: int, rows: slice) -> np.ndarray:
    """Frames ``rows`` (rows of one source episode) of camera ``key`` as uint8 ``(T, H, W, C)``."""
    frames = decode_episode_frames(source.dataset, key, episode, rows)
    if len(frames) != rows.stop - rows.start:
        raise SBRError(
            f"Decoded {len(frames)} frames of {key} for episode {episode} where "
            f"{rows.stop - rows.start} were expected; the video file may be corrupt."
        )
    return frames


def _write_reencoded(
    dataset_out, episodes: list[OutputEpisode], features: dict, progress: bool, chunk_frames: int
) -> None:
    """Writes every episode with :func:`write_episode`."""
    task_names: dict[int, dict[int, str]] = {}
    for ep in episodes:
        task_names.setdefault(id(ep.source), _task_names(ep.source.dataset))
    with _frames_bar(episodes, progress) as bar:
        for ep in episodes:
            write_episode(dataset_out, ep, features, task_names[id(ep.source)], chunk_frames)
            bar.update(ep.length)


def _frames_bar(episodes: list[OutputEpisode], progress: bool) -> tqdm:
    """A bar counting output frames (episodes differ in length, so a count of episodes misleads the ETA)."""
    total = sum(ep.length for ep in episodes)
    return tqdm(total=total, desc=f"Writing {len(episodes)} episodes", unit="frame", disable=not progress)


# ------------------------------------------------------------------------------------------------------
# Range path: parquet rows written with LeRobot's writer, videos linked and pointed at.
# ------------------------------------------------------------------------------------------------------


def _video_info_mismatch(episodes: list[OutputEpisode], video_keys: list[str]) -> str | None:
    """Why the sources' videos cannot share one ``info.json`` entry per camera, or None when they can."""
    sources = {id(ep.source): ep.source for ep in episodes}
    for key in video_keys:
        infos = []
        for src in sources.values():
            info = src.dataset.meta.features[src.source_key(key)].get("info") or {}
            infos.append({k: info.get(k) for k in _VIDEO_INFO_KEYS})
        if any(info != infos[0] for info in infos[1:]):
            return f"the sources encode {key} differently ({infos})"
    return None


def can_write_ranges(episodes: list[OutputEpisode], features: dict) -> str | None:
    """Why the output cannot be written as ranges of the source videos, or None when it can."""
    image_keys = [k for k, ft in features.items() if ft["dtype"] == "image"]
    if image_keys:
        return f"the source stores {image_keys} as images in the parquet files, not as videos"
    video_keys = [k for k, ft in features.items() if ft["dtype"] == "video"]
    return _video_info_mismatch(episodes, video_keys)


def _episode_columns(episode: OutputEpisode, features: dict) -> tuple[dict, list[str], float]:
    """The non-video columns of ``episode`` (user features, SBR ones, ``timestamp`` from 0 and
    ``frame_index``), its per-frame task names and the source ``timestamp`` of its first frame."""
    hf = episode.source.dataset.hf_dataset
    user_keys = [
        k
        for k, ft in features.items()
        if k not in SBR_FEATURES and k not in DEFAULT_KEYS and ft["dtype"] != "video"
    ]
    own = {k: episode.source.source_key(k) for k in user_keys}
    rows = hf.with_format("numpy", columns=[*own.values(), "task_index", "timestamp"])[_episode_rows(episode)]
    n = episode.length
    columns: dict = {}
    for key in user_keys:
        ft, values = features[key], rows[own[key]]
        if ft["dtype"] == "string":
            columns[key] = [str(v) for v in values]
        elif tuple(ft["shape"]) == (1,):
            columns[key] = np.asarray(values, dtype=ft["dtype"]).reshape(n)
        else:
            columns[key] = np.asarray(values, dtype=ft["dtype"]).reshape(n, *ft["shape"])
    columns.update(_sbr_columns(episode))
    timestamps = np.asarray(rows["timestamp"], dtype=np.float64).reshape(n)
    columns["timestamp"] = (timestamps - timestamps[0]).astype(np.float32)
    columns["frame_index"] = np.arange(n, dtype=np.int64)
    names = _task_names(episode.source.dataset)
    tasks = [names[int(t)] for t in np.asarray(rows["task_index"]).reshape(n)]
    return columns, tasks, float(timestamps[0])


@dataclass
class _RangeWriters:
    """What the range path writes with: the parquet rows, the video links, the sources' camera layouts."""

    rows: EpisodeRowsWriter
    videos: VideoRangeLinker
    sources: dict[int, SourceVideos]


def _write_range_episode(meta, episode: OutputEpisode, writers: _RangeWriters) -> None:
    """Writes one output episode: its rows to the parquet files, its videos as ranges of the source's."""
    from lerobot.datasets.compute_stats import compute_episode_stats

    features = meta.features
    columns, tasks, first_ts = _episode_columns(episode, features)
    n, index = episode.length, meta.total_episodes
    episode_tasks = list(dict.fromkeys(tasks))
    meta.save_episode_tasks(episode_tasks)
    columns["task_index"] = np.array([meta.get_task_index(t) for t in tasks], dtype=np.int64)
    columns["episode_index"] = np.full(n, index, dtype=np.int64)
    columns["index"] = np.arange(meta.total_frames, meta.total_frames + n, dtype=np.int64)
    plain = {k: ft for k, ft in features.items() if ft["dtype"] != "video"}
    stats = compute_episode_stats({k: columns[k] for k in plain}, plain)
    ep_metadata = writers.rows.write(columns)
    videos = writers.sources[id(episode.source)]
    for key in meta.video_keys:
        own_key = episode.source.source_key(key)
        ep_metadata.update(
            writers.videos.place(key, videos.range(own_key, episode.source_episode, first_ts, n))
        )
        stats[key] = videos.stats(own_key, episode.source_episode, n)
    meta.save_episode(index, n, episode_tasks, stats, ep_metadata)


def _write_ranges(
    dataset_out, episodes: list[OutputEpisode], template: SourceData, link_videos: bool, progress: bool
) -> None:
    """Writes every episode with :func:`_write_range_episode`; the cameras' ``info`` is the template's."""
    meta = dataset_out.meta
    for key in meta.video_keys:
        own = template.dataset.meta.features[template.source_key(key)]
        meta.info.features[key]["info"] = dict(own.get("info") or {})
    writers = _RangeWriters(
        rows=EpisodeRowsWriter(meta),
        videos=VideoRangeLinker(Path(meta.root), meta.video_path, meta.chunks_size, link=link_videos),
        sources={},
    )
    for ep in episodes:
        if id(ep.source) not in writers.sources:
            own_keys = [ep.source.source_key(k) for k in meta.video_keys]
            writers.sources[id(ep.source)] = SourceVideos(ep.source.dataset, own_keys)
    try:
        with _frames_bar(episodes, progress) as bar:
            for ep in episodes:
                _write_range_episode(meta, ep, writers)
                bar.update(ep.length)
    finally:
        writers.rows.close()
    logger.info(
        "Wrote %d episodes as ranges of the source videos (%d files linked, %d copied).",
        len(episodes),
        writers.videos.files_written["linked"],
        writers.videos.files_written["copied"],
    )


def write_dataset(
    output_repo_id: str,
    root: Path,
    episodes: list[OutputEpisode],
    template: SourceData,
    progress: bool = True,
    *,
    reencode: bool = False,
    link_videos: bool = True,
    chunk_frames: int = DEFAULT_CHUNK_FRAMES,
    source_stats: dict | None = None,
):
    """Creates the output LeRobotDataset in ``root`` (which must not exist) and writes every episode.

    By default no frame is decoded: the parquet rows are written with LeRobot's writer and each episode's
    camera frames are a range of (a hard link to, or a copy of) the source's video file
    (:mod:`lerobot_sbr.datasets.video_ranges`). ``reencode=True`` sends every frame through LeRobot's
    ``add_frame``/``save_episode`` instead (new video files holding exactly the output's frames); it is
    also used, with a warning, when the sources cannot be written as ranges (image features, or sources
    whose videos are encoded differently).

    Args:
        output_repo_id: Repo id of the output.
        root: Output folder (must not exist).
        episodes: Output episodes, in order.
        template: The source whose features and video settings the output takes.
        progress: Show a progress bar.
        reencode: Decode and re-encode every frame.
        link_videos: Hard-link the source video files when possible (copy them otherwise).
        chunk_frames: Frames decoded at once on the re-encoding path (memory is bounded by this, not by
            an episode's length).
        source_stats: The ``meta/stats.json`` of the dataset whose observation and action stats the output
            takes (:func:`with_source_stats`); None keeps the stats of the output's own frames.

    Returns:
        The finalised dataset (write mode closed).
    """
    from lerobot.datasets import LeRobotDataset

    features = output_features(template)
    has_video = any(ft["dtype"] == "video" for ft in features.values())
    if not reencode:
        why = can_write_ranges(episodes, features)
        if why is not None:
            logger.warning("Re-encoding the output's frames: %s.", why)
            reencode = True
    dataset_out = LeRobotDataset.create(
        repo_id=output_repo_id,
        fps=template.dataset.meta.fps,
        features=features,
        root=root,
        robot_type=template.dataset.meta.robot_type,
        use_videos=has_video,
    )
    try:
        if reencode:
            _write_reencoded(dataset_out, episodes, features, progress, chunk_frames)
        else:
            _write_ranges(dataset_out, episodes, template, link_videos, progress)
    finally:
        dataset_out.finalize()
    stats = dataset_out.meta.stats
    if source_stats is not None:
        stats = dataset_out.meta.stats = with_source_stats(stats, source_stats, template.key_map)
    write_sorted_stats(Path(root), stats)
    return dataset_out
