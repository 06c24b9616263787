"""Camera frames in the state: frozen image features (R3M, ResNet-18) or low-resolution frames (scratch).

:func:`camera_features` makes one pass per camera: the frames are decoded (:mod:`.camera_frames`, ahead of
the encoder in :mod:`.frame_loader`'s workers), encoded (:mod:`lerobot_sbr.frozen_encoders`), stored in the
feature cache (:mod:`.feature_cache`, which serves the next run without decoding) and returned as the
camera's state block. :func:`cache_camera_shard` and :func:`merge_camera_shards` split that work over
processes by episode (``accelerate launch``), through the same cache.
"""

from __future__ import annotations

import hashlib
import logging
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from lerobot_sbr.datasets.camera_frames import FrameChunk, camera_keys, source_chunks
from lerobot_sbr.datasets.feature_cache import FeatureCache, default_cache_dir
from lerobot_sbr.datasets.frame_loader import decoded_chunks, default_decode_workers
from lerobot_sbr.datasets.reading import SourceData
from lerobot_sbr.devices import AUTO, resolve_device
from lerobot_sbr.errors import ParameterError, SBRError
from lerobot_sbr.frozen_encoders import (
    INPUT_SIZE,
    file_sha256,
    load_imagenet_resnet18,
    load_r3m,
    resize_uint8_frames,
    resolve_r3m_weights,
    resolve_resnet18_weights,
)

logger = logging.getLogger(__name__)

IMAGE_FEATURES = ("r3m18", "r3m34", "r3m50", "resnet18", "scratch", "none")
PRETRAINED = ("r3m18", "r3m34", "r3m50", "resnet18")

FrameEncoder = Callable[[torch.Tensor], np.ndarray]
# The scratch frames' resize in the cache key: entries made by an older resize are not served.
SCRATCH_RESIZE = "uint8-bilinear-aa"


@dataclass
class ImageFeatureOptions:
    """How camera frames enter the state.

    Attributes:
        kind: One of ``IMAGE_FEATURES``; None picks ``r3m18`` when the dataset has cameras, else ``none``.
        cameras: Camera keys to use (None: all ``observation.images.*``).
        r3m_weights: R3M weights: a local file or a hub repo id (default: the variant's R3M repo).
        resnet_weights: ImageNet ResNet-18 weights file (default: torchvision's cache).
        scratch_size: Side of the frames the ``scratch`` encoder sees.
        cache_dir: Feature cache folder (default: under the LeRobot cache).
        device: Torch device for the encoder (``auto``: the GPU when there is one).
        batch_size: Frames per encoder forward.
        decode_workers: DataLoader processes decoding ahead of the encoder (None: 0 on the CPU, up to 4
            beside a GPU).
        progress: Show progress bars.
    """

    kind: str | None = None
    cameras: list[str] | None = None
    r3m_weights: str | None = None
    resnet_weights: str | None = None
    scratch_size: int = 32
    cache_dir: str | None = None
    device: str = AUTO
    batch_size: int = 64
    decode_workers: int | None = None
    progress: bool = True


@dataclass
class CameraFeatures:
    """The camera state blocks of one dataset.

    Attributes:
        kind: The resolved kind (``none`` when no cameras are used).
        blocks: Camera key -> float32 ``(N, d)`` features, or the scratch frames ``(N, 3, s, s)`` uint8.
        stats: What computing them took, as the report's ``image_features.cache`` shows it: ``cache_hits``,
            ``cache_misses`` (cameras); for misses ``frames`` (encoded), ``decode_s`` (decoding, in this
            process or summed over the decode workers), ``decode_wait_s`` (time the encoder waited for
            frames), ``encode_s`` (seconds); a key appears once it happened.
    """

    kind: str
    blocks: dict[str, np.ndarray]
    stats: dict


def resolve_kind(
    options: ImageFeatureOptions, dataset, key_map: dict[str, str] | None = None
) -> tuple[str, list[str]]:
    """The image-feature kind and camera keys (the dataset's own) to use for ``dataset``, whose features
    ``key_map`` renames (output -> own; :func:`~.camera_frames.camera_keys`)."""
    keys = camera_keys(dataset, options.cameras, key_map)
    kind = options.kind or ("r3m18" if keys else "none")
    if kind not in IMAGE_FEATURES:
        raise ParameterError("kind", f"unknown kind {kind!r}; choose one of {', '.join(IMAGE_FEATURES)}.")
    if kind != "none" and not keys:
        raise ParameterError(
            "kind",
            f"{kind} needs cameras, but the dataset has no video or image feature named (or mapped to) "
            "observation.images.*.",
            use_instead="none",
        )
    if options.scratch_size < 8:
        raise ParameterError("scratch_size", f"must be >= 8, got {options.scratch_size}.")
    return kind, keys if kind != "none" else []


def camera_features(source: SourceData, options: ImageFeatureOptions) -> CameraFeatures:
    """The camera state blocks for every frame of ``source``, from the feature cache when possible.

    Per camera: a cache hit is the block; a miss decodes the camera's frames, encodes them (the encoder is
    loaded on the first miss) and caches the result. One progress bar counts the frames of every camera to
    encode, so its rate and ETA are the whole job's.

    Raises:
        ParameterError: Unknown ``kind`` or ``cameras``, a ``scratch_size`` below 8.
        SBRError: Missing weights, or frames that do not decode to the dataset's frame count.
    """
    job = _Job.make(source, options)
    blocks = {key: job.cache.load(job.fields(key)) for key in job.keys}
    missing = [key for key, block in blocks.items() if block is None]
    if job.keys:
        job.count("cache_hits", len(job.keys) - len(missing))
        job.count("cache_misses", len(missing))
    with job.progress_bar(len(source.episode_index) * len(missing)) as bar:
        for key in missing:
            block = job.encode(key, source_chunks(source), bar)
            _check_block(block, len(source.episode_index), key, job.kind)
            job.cache.save(job.fields(key), block)
            blocks[key] = block
    blocks = {job.main_key(key): block for key, block in blocks.items()}
    return CameraFeatures(job.kind, blocks, {k: v for k, v in job.stats.items() if v})


def episode_shard(source: SourceData, rank: int, world: int) -> list[int]:
    """Process ``rank``'s share of the episodes of ``source``: the episodes that start in its 1/``world``
    of the frames, so the shards are contiguous and, in rank order, the rows in order."""
    lengths = np.array([source.episode_lengths[ep] for ep in source.episodes], dtype=np.int64)
    starts = np.cumsum(lengths) - lengths
    owner = starts * world // max(1, int(lengths.sum()))
    return [ep for ep, r in zip(source.episodes, owner, strict=True) if r == rank]


def cache_camera_shard(source: SourceData, options: ImageFeatureOptions, rank: int, world: int) -> dict:
    """Encodes this process's episodes (:func:`episode_shard`) of every camera the cache lacks and saves
    them as shard entries for :func:`merge_camera_shards`; returns the stats.

    Raises:
        SBRError: As :func:`camera_features`.
    """
    job = _Job.make(source, options)
    missing = [key for key in job.keys if not job.cache.has(job.fields(key))]
    chunks = source_chunks(source, episode_shard(source, rank, world))
    frames = sum(c.rows.stop - c.rows.start for c in chunks)
    if not chunks:
        return {}
    with job.progress_bar(frames * len(missing)) as bar:
        for key in missing:
            job.cache.save(job.fields(key, (rank, world)), job.encode(key, chunks, bar))
    return dict(job.stats)


def merge_camera_shards(source: SourceData, options: ImageFeatureOptions, world: int) -> None:
    """Joins the ``world`` shard entries of each camera the cache lacks into its whole-dataset entry (what
    :func:`camera_features` then finds) and removes the shard entries.

    Raises:
        SBRError: A shard entry is missing (a process failed), or the joined block has the wrong length.
    """
    job = _Job.make(source, options)
    for key in [k for k in job.keys if not job.cache.has(job.fields(k))]:
        ranks = [rank for rank in range(world) if episode_shard(source, rank, world)]
        parts = [job.cache.load(job.fields(key, (rank, world))) for rank in ranks]
        if any(part is None for part in parts):
            raise SBRError(
                f"The features of {key} of some processes are missing from the cache {job.cache.root}; "
                "a process failed: see its log, then run again."
            )
        block = np.concatenate(parts)
        _check_block(block, len(source.episode_index), key, job.kind)
        job.cache.save(job.fields(key), block)
        for rank in ranks:
            job.cache.remove(job.fields(key, (rank, world)))


@dataclass
class _Job:
    """What encoding one dataset's cameras needs: the kind, cameras, cache and weights, the encoder
    (loaded on first use) and the stats."""

    source: SourceData
    options: ImageFeatureOptions
    kind: str
    keys: list[str]
    device: str
    weights: Path | None
    weights_id: str | None
    cache: FeatureCache
    stats: dict = field(default_factory=dict)
    encoder: FrameEncoder | None = None

    @classmethod
    def make(cls, source: SourceData, options: ImageFeatureOptions) -> _Job:
        kind, keys = resolve_kind(options, source.dataset, source.key_map)  # cameras: output names
        weights = None if kind in ("none", "scratch") else _weights_path(kind, options)
        weights_id = f"scratch-{options.scratch_size}-{SCRATCH_RESIZE}" if kind == "scratch" else None
        weights_id = file_sha256(weights, 16) if weights is not None else weights_id
        cache = FeatureCache(options.cache_dir or default_cache_dir())
        device = resolve_device(options.device)
        return cls(source, options, kind, keys, device, weights, weights_id, cache)

    def main_key(self, key: str) -> str:
        """The output's name for this dataset's camera ``key`` (a camera or feature map)."""
        return next((main for main, own in self.source.key_map.items() if own == key), key)

    def fields(self, key: str, shard: tuple[int, int] | None = None) -> dict:
        fields = _cache_fields(self.source, key, self.kind, self.weights_id, self.options)
        return fields if shard is None else fields | {"shard": list(shard)}

    def count(self, name: str, amount: float = 1) -> None:
        _count(self.stats, name, amount)

    def progress_bar(self, total: int) -> tqdm:
        cameras = f"{len(self.keys)} camera{'s' * (len(self.keys) != 1)}"
        return tqdm(
            total=total,
            desc=f"Embedding frames ({self.kind}, {cameras})",
            unit="frame",
            disable=not self.options.progress or total == 0,
        )

    def encode(self, key: str, chunks: list[FrameChunk], bar: tqdm) -> np.ndarray:
        if self.encoder is None:
            self.encoder = _frame_encoder(self.kind, self.weights, self.options, self.device)
        workers = self.options.decode_workers
        workers = default_decode_workers(self.device) if workers is None else workers
        bar.set_postfix_str(key.removeprefix("observation.images."))
        frames = decoded_chunks(
            self.source.dataset, key, chunks, workers, pin_memory=torch.device(self.device).type == "cuda"
        )
        return _encode_frames(frames, self.encoder, self.device, self.options.batch_size, bar, self.stats)


def _count(stats: dict, name: str, amount: float = 1) -> None:
    stats[name] = stats.get(name, 0) + amount


def _weights_path(kind: str, options: ImageFeatureOptions) -> Path | None:
    """The encoder's weights file (None for ``scratch``), found before any cache lookup: its hash is part
    of the cache key."""
    if kind == "scratch":
        return None
    if kind == "resnet18":
        return resolve_resnet18_weights(options.resnet_weights)
    return resolve_r3m_weights(kind, options.r3m_weights)


def _cache_fields(
    source: SourceData, key: str, kind: str, weights_id: str, options: ImageFeatureOptions
) -> dict:
    """Everything one camera's block depends on: the cache entry's identity."""
    return {
        "dataset": _dataset_fingerprint(source.dataset, key),
        "camera": key,
        "encoder": kind,
        "weights": weights_id,
        "resolution": options.scratch_size if kind == "scratch" else INPUT_SIZE,
        "source_shape": list(source.dataset.meta.features[key]["shape"]),
        "frames": int(len(source.episode_index)),
    }


def _dataset_fingerprint(dataset, key: str) -> dict:
    """The dataset's identity for camera ``key``: names, sizes and modification times of the files the
    camera's frames come from (hashing their contents would cost as much as decoding them)."""
    root = Path(dataset.root).resolve()
    files = [root / "meta" / "info.json", *sorted((root / "meta" / "episodes").rglob("*.parquet"))]
    files += sorted((root / "videos" / key).rglob("*.mp4")) if (root / "videos" / key).exists() else []
    files += (
        sorted((root / "data").rglob("*.parquet")) if dataset.meta.features[key]["dtype"] != "video" else []
    )
    h = hashlib.sha256()
    for f in files:
        st = f.stat()
        h.update(f"{f.relative_to(root)}:{st.st_size}:{st.st_mtime_ns}".encode())
    return {
        "repo_id": dataset.repo_id,
        "root": str(root),
        "revision": getattr(dataset, "revision", None),
        "files": h.hexdigest()[:32],
    }


def _frame_encoder(
    kind: str, weights: Path | None, options: ImageFeatureOptions, device: str
) -> FrameEncoder:
    """Turns a uint8 batch of frames ``(B, 3, H, W)`` on the device into the block's rows: float32 features
    for pretrained encoders (fp16 autocast on CUDA), uint8 ``(B, 3, s, s)`` for ``scratch`` (resized as
    uint8: :func:`~lerobot_sbr.frozen_encoders.resize_uint8_frames`)."""
    if kind == "scratch":
        size = (options.scratch_size, options.scratch_size)
        return lambda batch: resize_uint8_frames(batch, size).cpu().numpy()
    model = load_imagenet_resnet18(str(weights)) if kind == "resnet18" else load_r3m(kind, str(weights))
    model = model.to(device)
    use_half = torch.device(device).type == "cuda"

    def encode(batch: torch.Tensor) -> np.ndarray:
        # Contiguous NCHW, whatever the decoder's layout: the convolutions' results depend on it in the last
        # bits, and the copy costs little beside the network.
        with torch.autocast("cuda", dtype=torch.float16, enabled=use_half):
            return model(batch.contiguous().float()).float().cpu().numpy()

    return encode


@torch.no_grad()
def _encode_frames(
    frames: Iterable[tuple[torch.Tensor, float]],
    encoder: FrameEncoder,
    device: str,
    batch_size: int,
    bar: tqdm,
    stats: dict,
) -> np.ndarray:
    """Runs ``encoder`` over uint8 frame chunks in batches of ``batch_size`` (never across chunks).

    Args:
        frames: ``(chunk, decode_seconds)`` pairs, decoded as they are iterated (:mod:`.frame_loader`).
        encoder: See :func:`_frame_encoder`.
        device: Where the encoder runs.
        batch_size: Frames per forward.
        bar: Progress bar to advance by each chunk's frames.
        stats: Gets ``frames``, ``decode_s``, ``decode_wait_s`` and ``encode_s`` added.
    """
    out: list[np.ndarray] = []
    t0 = time.perf_counter()
    for chunk, decode_s in frames:
        t1 = time.perf_counter()
        _count(stats, "decode_wait_s", t1 - t0)
        _count(stats, "decode_s", decode_s)
        for i in range(0, len(chunk), batch_size):
            out.append(encoder(chunk[i : i + batch_size].to(device, non_blocking=True)))
        bar.update(len(chunk))
        _count(stats, "frames", len(chunk))
        t0 = time.perf_counter()
        _count(stats, "encode_s", t0 - t1)
    return np.concatenate(out) if out else np.zeros((0,), np.float32)


def _check_block(block: np.ndarray, frames: int, key: str, kind: str) -> None:
    """Raises :class:`SBRError` unless ``block`` has a row per frame, all finite."""
    if len(block) != frames:
        raise SBRError(
            f"Decoded {len(block)} frames of {key} where the dataset has {frames}; the videos may be "
            "corrupt or out of sync with the data files."
        )
    if kind != "scratch" and not np.isfinite(block).all():
        raise SBRError(f"The {kind} features of {key} hold NaN or inf; check the weights file.")
