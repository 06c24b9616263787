"""Pointing output episodes at frame ranges of the source's video files, without decoding them.

LeRobot v3 stores an episode's camera frames as a time range of a shared mp4 file: ``meta/episodes`` holds,
per video key, ``videos/<key>/chunk_index``, ``file_index``, ``from_timestamp`` and ``to_timestamp``, and the
reader decodes frame ``t`` of an episode at ``from_timestamp + timestamp[t]`` of that file. Every retrieval
output episode is a contiguous range of one source episode, so its frames are already encoded in the source's
files: :class:`VideoRangeLinker` hard-links (or copies) those files into the output and returns each output
episode's range.

One output video file holds output episodes in increasing time order without overlap: LeRobot's
``dataset_tools`` (``delete_episodes``, ``split_dataset``) re-cut a file with mixed kept/deleted episodes
assuming exactly that layout. An episode that would break it (it starts before the end of the last episode
placed in every existing copy of its source file) gets a new copy of the file; with hard links a copy costs
no disk space.
"""

from __future__ import annotations

import logging
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

logger = logging.getLogger(__name__)

# Two ranges closer than this (seconds) are treated as touching, not overlapping (float rounding of k / fps).
_TIME_EPS = 1e-6
VIDEO_STAT_PREFIX = "stats/"


@dataclass
class _OutputFile:
    """One output video file: where it is and where its last placed episode ends."""

    chunk_index: int
    file_index: int
    end_timestamp: float


@dataclass(frozen=True)
class SourceRange:
    """A contiguous frame range of one source episode's video of one camera.

    Attributes:
        path: The source video file.
        from_timestamp: Time in ``path`` of the range's first frame.
        length: Frames in the range.
        fps: Frames per second.
    """

    path: Path
    from_timestamp: float
    length: int
    fps: float

    @property
    def to_timestamp(self) -> float:
        """End of the range (exclusive), as LeRobot stores ``to_timestamp``."""
        return self.from_timestamp + self.length / self.fps


def _link_or_copy(src: Path, dst: Path, link: bool) -> str:
    """Hard-links ``src`` to ``dst`` (falls back to a copy across filesystems); returns what it did."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    if link:
        try:
            os.link(src, dst)
            return "linked"
        except OSError as e:  # other filesystem, no hard-link support, permissions
            logger.debug("Could not hard-link %s (%s); copying it.", src, e)
    shutil.copyfile(src, dst)
    return "copied"


class VideoRangeLinker:
    """Places output episodes on ranges of (links to) the source's video files.

    Args:
        root: The output dataset's folder.
        video_path: The output's ``info.json`` ``video_path`` template.
        chunks_size: Files per chunk folder (``info.json`` ``chunks_size``).
        link: Hard-link the source files (True) or always copy them.
    """

    def __init__(self, root: Path, video_path: str, chunks_size: int, link: bool = True) -> None:
        self.root = Path(root)
        self.video_path = video_path
        self.chunks_size = chunks_size
        self.link = link
        self._copies: dict[tuple[str, Path], list[_OutputFile]] = {}
        self._next_file: dict[str, int] = {}
        self.files_written: dict[str, int] = {"linked": 0, "copied": 0}

    def _new_copy(self, key: str, src: Path) -> _OutputFile:
        n = self._next_file.get(key, 0)
        self._next_file[key] = n + 1
        out = _OutputFile(
            chunk_index=n // self.chunks_size, file_index=n % self.chunks_size, end_timestamp=0.0
        )
        dst = self.root / self.video_path.format(
            video_key=key, chunk_index=out.chunk_index, file_index=out.file_index
        )
        how = _link_or_copy(src, dst, self.link)
        self.files_written[how] += 1
        logger.debug("%s %s -> %s", how.capitalize(), src, dst)
        return out

    def place(self, key: str, rng: SourceRange) -> dict:
        """Chooses (or makes) the output file of ``rng`` and returns the episode's video metadata for ``key``.

        Returns:
            ``videos/<key>/chunk_index``, ``file_index``, ``from_timestamp`` and ``to_timestamp``.
        """
        copies = self._copies.setdefault((key, rng.path.resolve()), [])
        target = next((c for c in copies if c.end_timestamp <= rng.from_timestamp + _TIME_EPS), None)
        if target is None:
            target = self._new_copy(key, rng.path)
            copies.append(target)
        target.end_timestamp = rng.to_timestamp
        return {
            f"videos/{key}/chunk_index": target.chunk_index,
            f"videos/{key}/file_index": target.file_index,
            f"videos/{key}/from_timestamp": rng.from_timestamp,
            f"videos/{key}/to_timestamp": rng.to_timestamp,
        }


def _read_episodes_table(root: Path, keys: list[str]) -> list[dict]:
    """Rows of ``meta/episodes`` with the columns of ``keys`` (LeRobot's ``load_episodes`` drops stats)."""
    import pyarrow.dataset as pads

    files = sorted((Path(root) / "meta" / "episodes").rglob("*.parquet"))
    table = pads.dataset([str(f) for f in files], format="parquet").to_table()
    prefixes = tuple(f"videos/{k}/" for k in keys) + tuple(f"{VIDEO_STAT_PREFIX}{k}/" for k in keys)
    wanted = [c for c in table.column_names if c.startswith(prefixes)]
    return table.select(["episode_index", "length", *wanted]).to_pylist()


class SourceVideos:
    """The camera layout and per-episode camera stats of a source dataset, read once from ``meta/episodes``.

    Stats: LeRobot computes an episode's image stats from a subsample of its frames, so the exact stats of a
    sub-range cannot be derived from them, and recomputing them would mean decoding. An output episode gets
    the stats of the source episode it comes from (exact when it is the whole episode), with ``count``
    scaled by the share of the episode it keeps, so that aggregating weighs it by its length. A source
    episode without stored stats gets the source dataset's stats.

    Args:
        dataset: The source ``LeRobotDataset``.
        keys: Its camera (video) keys.
    """

    def __init__(self, dataset, keys: list[str]) -> None:
        self.dataset = dataset
        self.root = Path(dataset.root)
        self._episodes = {int(row["episode_index"]): row for row in _read_episodes_table(self.root, keys)}

    def range(self, key: str, episode: int, first_timestamp: float, length: int) -> SourceRange:
        """The range of camera ``key`` of ``episode`` that starts at its frame of ``first_timestamp``.

        Args:
            key: A video feature.
            episode: Source episode index.
            first_timestamp: The ``timestamp`` column of the range's first frame (seconds from episode start).
            length: Frames in the range.
        """
        row = self._episodes[episode]
        path = self.root / self.dataset.meta.video_path.format(
            video_key=key,
            chunk_index=int(row[f"videos/{key}/chunk_index"]),
            file_index=int(row[f"videos/{key}/file_index"]),
        )
        start = float(row[f"videos/{key}/from_timestamp"]) + float(first_timestamp)
        return SourceRange(path=path, from_timestamp=start, length=length, fps=float(self.dataset.meta.fps))

    def _stored_stats(self, key: str, episode: int) -> dict[str, np.ndarray]:
        prefix = f"{VIDEO_STAT_PREFIX}{key}/"
        row = self._episodes[episode]
        stats = {
            c[len(prefix) :]: np.asarray(v, dtype=np.float64)
            for c, v in row.items()
            if c.startswith(prefix) and v is not None
        }
        if stats:
            return stats
        logger.warning("Source episode %d has no stats for %s; using the dataset's.", episode, key)
        return {k: np.asarray(v, dtype=np.float64) for k, v in self.dataset.meta.stats[key].items()}

    def stats(self, key: str, episode: int, length: int) -> dict[str, np.ndarray]:
        """Stats of camera ``key`` for an output episode of ``length`` frames of source ``episode``."""
        stats = self._stored_stats(key, episode)
        source_length = int(self._episodes[episode]["length"])
        count = int(np.asarray(stats.get("count", [source_length])).reshape(-1)[0])
        stats["count"] = np.array([max(1, round(count * length / source_length))], dtype=np.int64)
        return stats
