"""Decoding a LeRobotDataset's camera videos episode by episode (never frame by frame)."""

from __future__ import annotations

import functools
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import torch

from lerobot_sbr.datasets.reading import IMAGE_PREFIX
from lerobot_sbr.errors import ParameterError, SBRError

if TYPE_CHECKING:
    from lerobot_sbr.datasets.reading import SourceData

DEFAULT_MAX_FRAMES = 256


def camera_key(name: str) -> str:
    """A camera name as a feature key (``wrist`` -> ``observation.images.wrist``)."""
    return name if name.startswith(IMAGE_PREFIX) else IMAGE_PREFIX + name


def camera_keys(
    dataset, cameras: list[str] | None = None, key_map: dict[str, str] | None = None
) -> list[str]:
    """The dataset's camera features, or the chosen subset, validated, as the dataset's own keys.

    A camera is a video or image feature whose name in the output is ``observation.images.*``: its own name,
    or the one ``key_map`` renames it to (so ``observation.wrist_rgb`` mapped to
    ``observation.images.wrist`` is a camera, read from its own key).

    Args:
        dataset: A loaded ``LeRobotDataset``.
        cameras: Output names (full, or the part after ``observation.images.``) to keep; None for all.
        key_map: The output's key -> the dataset's, for features stored under other names.

    Raises:
        ParameterError: For ``cameras``: a name that is not one of the cameras.
    """
    output_name = {own: output for output, own in (key_map or {}).items()}
    own_key = {output_name.get(k, k): k for k in dataset.meta.camera_keys}
    available = [name for name in own_key if name.startswith(IMAGE_PREFIX)]
    if cameras is None:
        return [own_key[name] for name in available]
    chosen = []
    for name in cameras:
        key = camera_key(name)
        if key not in available:
            raise ParameterError(
                "cameras",
                f"names {name!r}, which is not a camera of the dataset; its cameras are "
                f"{available or 'none'}.",
            )
        chosen.append(own_key[key])
    return chosen


class FrameChunk(NamedTuple):
    """At most ``DEFAULT_MAX_FRAMES`` consecutive rows of one episode: the unit of decoding (and of the
    encoder's batches, so features do not depend on how the episodes are split over processes)."""

    episode: int
    rows: slice


def episode_chunks(episode: int, rows: slice, max_frames: int = DEFAULT_MAX_FRAMES) -> list[FrameChunk]:
    """``rows`` of ``episode`` cut into chunks of at most ``max_frames`` rows."""
    return [
        FrameChunk(episode, slice(i, min(rows.stop, i + max_frames)))
        for i in range(rows.start, rows.stop, max_frames)
    ]


def source_chunks(source: SourceData, episodes: list[int] | None = None) -> list[FrameChunk]:
    """The chunks of ``episodes`` of ``source`` (all of them by default), in row order."""
    chunks = []
    for episode in source.episodes if episodes is None else episodes:
        start = source.row_of_episode_start[episode]
        chunks += episode_chunks(episode, slice(start, start + source.episode_lengths[episode]))
    return chunks


def decode_chunk(dataset, key: str, chunk: FrameChunk) -> torch.Tensor:
    """The frames of ``chunk`` of camera ``key`` as uint8 ``(T, 3, H, W)``.

    Video cameras are decoded in one call (:func:`decode_video`: LeRobot's decoder, the frames in
    channels-last memory); image cameras (stored in the parquet files) are read column-wise.

    Raises:
        SBRError: The video file does not decode.
    """
    if dataset.meta.features[key]["dtype"] == "video":
        return _decode_video_rows(dataset, key, chunk)
    images = dataset.hf_dataset.with_format(None)[chunk.rows][key]
    arrays = [np.asarray(img.convert("RGB") if hasattr(img, "convert") else img) for img in images]
    batch = torch.from_numpy(np.stack(arrays))
    if batch.shape[-1] == 3:
        batch = batch.permute(0, 3, 1, 2)
    if batch.dtype != torch.uint8:
        batch = (batch.float() * (255.0 if batch.is_floating_point() else 1.0)).round().clamp(0, 255)
        batch = batch.to(torch.uint8)
    return batch.contiguous()


def _decode_video_rows(dataset, key: str, chunk: FrameChunk) -> torch.Tensor:
    from_ts = float(dataset.meta.episodes[chunk.episode][f"videos/{key}/from_timestamp"])
    timestamps = np.asarray(
        dataset.hf_dataset.with_format("numpy", columns=["timestamp"])[chunk.rows]["timestamp"]
    )
    timestamps = from_ts + timestamps.reshape(-1).astype(np.float64)
    path = Path(dataset.root) / dataset.meta.get_video_file_path(chunk.episode, key)
    try:
        return decode_video(path, timestamps.tolist(), dataset.tolerance_s)
    except Exception as e:
        raise SBRError(
            f"Could not decode {path} (camera {key}, episode {chunk.episode}): {type(e).__name__}: "
            f"{e}. The video file may be corrupt; re-download the dataset."
        ) from e


@functools.cache
def _decoder_cache():
    """LeRobot's ``VideoDecoderCache`` of this process (each decode worker process gets its own)."""
    from lerobot.datasets.video_utils import VideoDecoderCache

    return VideoDecoderCache()


def decode_video(path: Path, timestamps: list[float], tolerance_s: float) -> torch.Tensor:
    """The frames of ``path`` at ``timestamps`` (seconds) as uint8 ``(T, 3, H, W)``.

    With torchcodec (LeRobot's default backend) this is LeRobot's ``decode_video_frames_torchcodec`` (the
    same decoder cache, frame indices and timestamp tolerance check) without its last step, which stacks the
    frames one by one into a new NCHW tensor: the frames are returned as torchcodec decodes them, in
    channels-last memory (``(T, 3, H, W)`` strides of an ``(T, H, W, 3)`` array). That copy cost a third of
    the decoding time on 480x640 frames, and the uint8 resize of the scratch features is several times faster
    in channels-last memory (:func:`~lerobot_sbr.frozen_encoders.resize_uint8_frames`). Other backends go
    through ``decode_video_frames``.

    Raises:
        FrameTimestampError: A timestamp has no frame within ``tolerance_s``.
    """
    from lerobot.datasets.video_utils import FrameTimestampError, decode_video_frames
    from lerobot.utils.import_utils import get_safe_default_video_backend

    if get_safe_default_video_backend() != "torchcodec":
        return decode_video_frames(path, timestamps, tolerance_s, return_uint8=True)
    decoder = _decoder_cache().get_decoder(str(path))
    fps = decoder.metadata.average_fps
    batch = decoder.get_frames_at(indices=[round(ts * fps) for ts in timestamps])
    query = torch.tensor(timestamps)  # float32, as LeRobot compares them
    loaded = torch.tensor(batch.pts_seconds.tolist())
    distance, closest = (query[:, None] - loaded[None, :]).abs().min(1)
    if not (distance < tolerance_s).all():
        raise FrameTimestampError(
            f"Timestamps {query[distance >= tolerance_s].tolist()} of {path} have no frame within "
            f"{tolerance_s} s (closest: {loaded[closest[distance >= tolerance_s]].tolist()})."
        )
    if torch.equal(closest, torch.arange(len(timestamps))):
        return batch.data
    return batch.data[closest]


def iter_episode_frames(
    dataset, key: str, episode: int, rows: slice, max_frames: int = DEFAULT_MAX_FRAMES
) -> Iterator[torch.Tensor]:
    """Yields frames of ``rows`` (rows of one episode) of camera ``key`` as uint8 ``(T, 3, H, W)`` chunks of
    at most ``max_frames`` frames (one chunk for most episodes), so memory stays bounded on long episodes."""
    for chunk in episode_chunks(episode, rows, max_frames):
        yield decode_chunk(dataset, key, chunk)


def iter_source_frames(source: SourceData, key: str) -> Iterator[torch.Tensor]:
    """Yields every frame of camera ``key`` of ``source`` in row order, as uint8 ``(T, 3, H, W)`` chunks.

    Rows are stored episode by episode (:func:`~lerobot_sbr.datasets.reading.read_source` checks it).
    """
    for chunk in source_chunks(source):
        yield decode_chunk(source.dataset, key, chunk)


def decode_episode_frames(dataset, key: str, episode: int, rows: slice) -> np.ndarray:
    """All frames of ``rows`` of camera ``key`` as one uint8 ``(T, H, W, C)`` array."""
    chunks = list(iter_episode_frames(dataset, key, episode, rows))
    frames = torch.cat(chunks) if chunks else torch.zeros((0, 3, 1, 1), dtype=torch.uint8)
    return frames.permute(0, 2, 3, 1).contiguous().numpy()
