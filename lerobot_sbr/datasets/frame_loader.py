"""Camera frames decoded ahead of the encoder: a torch DataLoader over frame chunks.

With ``workers`` > 0 the chunks are decoded in DataLoader worker processes while the encoder runs on the
previous ones (and, on CUDA, copied from pinned memory); with 0 they are decoded in this process. Either way
the chunks arrive in row order and are the same tensors.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator

import torch
from torch.utils.data import DataLoader, Dataset

from lerobot_sbr.datasets.camera_frames import FrameChunk, decode_chunk
from lerobot_sbr.errors import SBRError

MAX_AUTO_WORKERS = 4


def default_decode_workers(device: str) -> int:
    """Decode workers when none are asked for: up to 4 beside a GPU encoder (decoding is then the
    bottleneck), none on the CPU (the encoder already uses every core)."""
    if torch.device(device).type == "cpu":
        return 0
    return max(1, min(MAX_AUTO_WORKERS, (os.cpu_count() or 2) - 1))


class _ChunkDecoder(Dataset):
    """Item i: chunk i decoded, with the seconds decoding took; an :class:`SBRError` is returned, not
    raised, so it reaches the user as its own message rather than as a worker traceback."""

    def __init__(self, dataset, key: str, chunks: list[FrameChunk]):
        self.dataset, self.key, self.chunks = dataset, key, chunks

    def __len__(self) -> int:
        return len(self.chunks)

    def __getitem__(self, i: int) -> tuple[torch.Tensor, float] | SBRError:
        start = time.perf_counter()
        try:
            frames = decode_chunk(self.dataset, self.key, self.chunks[i])
        except SBRError as e:
            return SBRError(str(e))
        return frames, time.perf_counter() - start


def decoded_chunks(
    dataset, key: str, chunks: list[FrameChunk], workers: int, pin_memory: bool = False
) -> Iterator[tuple[torch.Tensor, float]]:
    """Yields ``(frames, decode_seconds)`` for each chunk of camera ``key``, in order.

    Args:
        dataset: A loaded ``LeRobotDataset``.
        key: Camera feature key.
        chunks: What to decode (:func:`~lerobot_sbr.datasets.camera_frames.source_chunks`).
        workers: DataLoader worker processes (0: decode here).
        pin_memory: Put the frames in pinned memory (for asynchronous copies to a GPU).

    Raises:
        SBRError: A chunk did not decode.
    """
    loader = DataLoader(
        _ChunkDecoder(dataset, key, chunks),
        batch_size=None,
        num_workers=workers,
        pin_memory=pin_memory,
        prefetch_factor=2 if workers else None,
    )
    for item in loader:
        if isinstance(item, SBRError):
            raise item
        yield item
