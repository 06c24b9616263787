"""Camera frames in the state: frozen image features (R3M, ResNet-18) or low-resolution frames (scratch).

:func:`camera_features` makes one pass per camera: the frames are decoded (:mod:`.camera_frames`), encoded
(:mod:`lerobot_sbr.frozen_encoders`), stored in the feature cache (:mod:`.feature_cache`, which serves the
next run without decoding) and returned as the camera's state block.
"""

from __future__ import annotations

import hashlib
import logging
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from lerobot_sbr.datasets.camera_frames import camera_keys, iter_source_frames
from lerobot_sbr.datasets.feature_cache import FeatureCache, default_cache_dir
from lerobot_sbr.datasets.reading import SourceData
from lerobot_sbr.errors import SBRError
from lerobot_sbr.frozen_encoders import (
    INPUT_SIZE,
    file_sha256,
    load_imagenet_resnet18,
    load_r3m,
    resize_frames,
    resolve_r3m_weights,
    resolve_resnet18_weights,
)

logger = logging.getLogger(__name__)

IMAGE_FEATURES = ("r3m18", "r3m34", "r3m50", "resnet18", "scratch", "none")
PRETRAINED = ("r3m18", "r3m34", "r3m50", "resnet18")

FrameEncoder = Callable[[torch.Tensor], np.ndarray]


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
        device: Torch device for the encoder.
        batch_size: Frames per encoder forward.
        progress: Show progress bars.
    """

    kind: str | None = None
    cameras: list[str] | None = None
    r3m_weights: str | None = None
    resnet_weights: str | None = None
    scratch_size: int = 32
    cache_dir: str | None = None
    device: str = "cpu"
    batch_size: int = 64
    progress: bool = True


@dataclass
class CameraFeatures:
    """The camera state blocks of one dataset.

    Attributes:
        kind: The resolved kind (``none`` when no cameras are used).
        blocks: Camera key -> float32 ``(N, d)`` features, or the scratch frames ``(N, 3, s, s)`` uint8.
        stats: What computing them took, as the report's ``image_features.cache`` shows it: ``cache_hits``,
            ``cache_misses`` (cameras), ``decode_s``, ``encode_s`` (seconds); a key appears once it happened.
    """

    kind: str
    blocks: dict[str, np.ndarray]
    stats: dict


def resolve_kind(options: ImageFeatureOptions, dataset) -> tuple[str, list[str]]:
    """The image-feature kind and camera keys to use for ``dataset``."""
    keys = camera_keys(dataset, options.cameras)
    kind = options.kind or ("r3m18" if keys else "none")
    if kind not in IMAGE_FEATURES:
        raise SBRError(f"Unknown --image-features {kind!r}; choose one of {', '.join(IMAGE_FEATURES)}.")
    if kind != "none" and not keys:
        raise SBRError(
            f"--image-features {kind} needs cameras, but the dataset has no observation.images.* "
            "feature; use --image-features none."
        )
    if options.scratch_size < 8:
        raise SBRError(f"--scratch-size must be >= 8, got {options.scratch_size}.")
    return kind, keys if kind != "none" else []


def camera_features(source: SourceData, options: ImageFeatureOptions) -> CameraFeatures:
    """The camera state blocks for every frame of ``source``, from the feature cache when possible.

    Per camera: a cache hit is the block; a miss decodes the camera's frames, encodes them (the encoder is
    loaded on the first miss) and caches the result.

    Raises:
        SBRError: Unknown kind or cameras, missing weights, or frames that do not decode to the dataset's
            frame count.
    """
    kind, keys = resolve_kind(options, source.dataset)
    stats: dict = {}
    if kind == "none":
        return CameraFeatures(kind, {}, stats)
    weights = _weights_path(kind, options)
    weights_id = f"scratch-{options.scratch_size}" if weights is None else file_sha256(weights, 16)
    cache = FeatureCache(options.cache_dir or default_cache_dir())
    n_frames = len(source.episode_index)
    encoder: FrameEncoder | None = None
    blocks: dict[str, np.ndarray] = {}
    for key in keys:
        fields = _cache_fields(source, key, kind, weights_id, options)
        block = cache.load(fields)
        _count(stats, "cache_hits" if block is not None else "cache_misses")
        if block is None:
            if encoder is None:
                encoder = _frame_encoder(kind, weights, options)
            frames = iter_source_frames(source, key)
            block = _encode_frames(frames, n_frames, encoder, f"{key} ({kind})", options, stats)
            _check_block(block, n_frames, key, kind)
            cache.save(fields, block)
        blocks[key] = block
    return CameraFeatures(kind, blocks, stats)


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


def _frame_encoder(kind: str, weights: Path | None, options: ImageFeatureOptions) -> FrameEncoder:
    """Turns a float batch of frames ``(B, 3, H, W)`` in [0, 255] on the device into the block's rows:
    float32 features for pretrained encoders (fp16 autocast on CUDA), uint8 ``(B, 3, s, s)`` for
    ``scratch``."""
    if kind == "scratch":
        size = (options.scratch_size, options.scratch_size)
        return lambda batch: resize_frames(batch, size).round().clamp(0, 255).to(torch.uint8).cpu().numpy()
    model = load_imagenet_resnet18(str(weights)) if kind == "resnet18" else load_r3m(kind, str(weights))
    model = model.to(options.device)
    use_half = torch.device(options.device).type == "cuda"

    def encode(batch: torch.Tensor) -> np.ndarray:
        with torch.autocast("cuda", dtype=torch.float16, enabled=use_half):
            return model(batch).float().cpu().numpy()

    return encode


@torch.no_grad()
def _encode_frames(
    frames: Iterable[torch.Tensor],
    total: int,
    encoder: FrameEncoder,
    name: str,
    options: ImageFeatureOptions,
    stats: dict,
) -> np.ndarray:
    """Runs ``encoder`` over uint8 frame chunks in batches of ``options.batch_size``.

    Args:
        frames: The chunks, decoded as they are iterated.
        total: Frames expected (for the progress bar).
        encoder: See :func:`_frame_encoder`.
        name: What the progress bar names.
        options: Device, batch size, progress.
        stats: Gets the seconds spent decoding (waiting on ``frames``) and encoding added.
    """
    device = torch.device(options.device)
    out: list[np.ndarray] = []
    bar = tqdm(total=total, desc=f"Embedding {name}", unit="frame", disable=not options.progress)
    t_decode = t_encode = 0.0
    t0 = time.perf_counter()
    for chunk in frames:
        t1 = time.perf_counter()
        t_decode += t1 - t0
        for i in range(0, len(chunk), options.batch_size):
            out.append(encoder(chunk[i : i + options.batch_size].to(device, non_blocking=True).float()))
        bar.update(len(chunk))
        t0 = time.perf_counter()
        t_encode += t0 - t1
    bar.close()
    _count(stats, "decode_s", t_decode)
    _count(stats, "encode_s", t_encode)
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
