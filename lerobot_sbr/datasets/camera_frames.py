"""Decoding a LeRobotDataset's camera videos episode by episode (never frame by frame)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from lerobot_sbr.datasets.reading import IMAGE_PREFIX
from lerobot_sbr.errors import SBRError

if TYPE_CHECKING:
    from lerobot_sbr.datasets.reading import SourceData

DEFAULT_MAX_FRAMES = 256


def camera_keys(dataset, cameras: list[str] | None = None) -> list[str]:
    """The dataset's camera features (``observation.images.*``), or the chosen subset, validated.

    Args:
        dataset: A loaded ``LeRobotDataset``.
        cameras: Keys (full, or the part after ``observation.images.``) to keep; None for all.
    """
    available = [k for k in dataset.meta.camera_keys if k.startswith(IMAGE_PREFIX)]
    if cameras is None:
        return available
    chosen = []
    for name in cameras:
        key = name if name.startswith(IMAGE_PREFIX) else IMAGE_PREFIX + name
        if key not in available:
            raise SBRError(
                f"--cameras names {name!r}, which the dataset does not have; its cameras are "
                f"{available or 'none'}."
            )
        chosen.append(key)
    return chosen


def iter_episode_frames(
    dataset, key: str, episode: int, rows: slice, max_frames: int = DEFAULT_MAX_FRAMES
) -> Iterator[torch.Tensor]:
    """Yields frames of ``rows`` (rows of one episode) of camera ``key`` as uint8 ``(T, 3, H, W)`` chunks.

    Video cameras are decoded with LeRobot's ``decode_video_frames``, one call per chunk of at most
    ``max_frames`` frames (one call for most episodes), so memory stays bounded on long episodes. Image
    cameras (stored in the parquet files) are read column-wise.
    """
    feature = dataset.meta.features[key]
    if feature["dtype"] == "video":
        from lerobot.datasets.video_utils import decode_video_frames

        ep_meta = dataset.meta.episodes[episode]
        from_ts = float(ep_meta[f"videos/{key}/from_timestamp"])
        timestamps = np.asarray(
            dataset.hf_dataset.with_format("numpy", columns=["timestamp"])[rows]["timestamp"]
        )
        timestamps = from_ts + timestamps.reshape(-1).astype(np.float64)
        path = Path(dataset.root) / dataset.meta.get_video_file_path(episode, key)
        for i in range(0, len(timestamps), max_frames):
            try:
                frames = decode_video_frames(
                    path, timestamps[i : i + max_frames].tolist(), dataset.tolerance_s, return_uint8=True
                )
            except Exception as e:
                raise SBRError(
                    f"Could not decode {path} (camera {key}, episode {episode}): {type(e).__name__}: "
                    f"{e}. The video file may be corrupt; re-download the dataset."
                ) from e
            yield frames
    else:
        start, stop = rows.start, rows.stop
        for i in range(start, stop, max_frames):
            images = dataset.hf_dataset.with_format(None)[i : min(stop, i + max_frames)][key]
            arrays = [np.asarray(img.convert("RGB") if hasattr(img, "convert") else img) for img in images]
            batch = torch.from_numpy(np.stack(arrays))
            if batch.shape[-1] == 3:
                batch = batch.permute(0, 3, 1, 2)
            if batch.dtype != torch.uint8:
                batch = (batch.float() * (255.0 if batch.is_floating_point() else 1.0)).round().clamp(0, 255)
                batch = batch.to(torch.uint8)
            yield batch.contiguous()


def iter_source_frames(source: SourceData, key: str) -> Iterator[torch.Tensor]:
    """Yields every frame of camera ``key`` of ``source`` in row order, as uint8 ``(T, 3, H, W)`` chunks.

    Rows are stored episode by episode (:func:`~lerobot_sbr.datasets.reading.read_source` checks it), so
    the episodes are decoded one after the other with :func:`iter_episode_frames`.
    """
    for episode in source.episodes:
        start = source.row_of_episode_start[episode]
        rows = slice(start, start + source.episode_lengths[episode])
        yield from iter_episode_frames(source.dataset, key, episode, rows)


def decode_episode_frames(dataset, key: str, episode: int, rows: slice) -> np.ndarray:
    """All frames of ``rows`` of camera ``key`` as one uint8 ``(T, H, W, C)`` array."""
    chunks = list(iter_episode_frames(dataset, key, episode, rows))
    frames = torch.cat(chunks) if chunks else torch.zeros((0, 3, 1, 1), dtype=torch.uint8)
    return frames.permute(0, 2, 3, 1).contiguous().numpy()
