"""Camera frames in the state: frozen image features (R3M, ResNet-18) or low-resolution frames (scratch)."""

from __future__ import annotations

import hashlib
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F  # noqa: N812
from tqdm.auto import tqdm

from lerobot_sbr.datasets.camera_frames import camera_keys, iter_episode_frames
from lerobot_sbr.datasets.feature_cache import FeatureCache, cache_key, default_cache_dir
from lerobot_sbr.datasets.reading import SourceData
from lerobot_sbr.errors import SBRError
from lerobot_sbr.frozen_encoders import file_sha256, load_imagenet_resnet18, load_r3m, resolve_r3m_weights

logger = logging.getLogger(__name__)

IMAGE_FEATURES = ("r3m18", "r3m34", "r3m50", "resnet18", "scratch", "none")
PRETRAINED = ("r3m18", "r3m34", "r3m50", "resnet18")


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
    stats: dict = field(default_factory=dict)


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


def _weights_identity(kind: str, options: ImageFeatureOptions) -> tuple[str, Path | None]:
    if kind == "scratch":
        return f"scratch-{options.scratch_size}", None
    if kind == "resnet18":
        from lerobot_sbr.frozen_encoders import RESNET18_IMAGENET_FILE

        path = Path(
            options.resnet_weights or Path(torch.hub.get_dir()) / "checkpoints" / RESNET18_IMAGENET_FILE
        )
        if not path.exists():
            load_imagenet_resnet18(options.resnet_weights)  # raises the error that names the fix
    else:
        path = resolve_r3m_weights(kind, options.r3m_weights)
    return file_sha256(path, 16), path


def _load_encoder(kind: str, options: ImageFeatureOptions, path: Path):
    if kind == "resnet18":
        return load_imagenet_resnet18(str(path))
    return load_r3m(kind, str(path))


def _dataset_fingerprint(dataset, key: str) -> dict:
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


@torch.no_grad()
def _extract(source: SourceData, key: str, kind: str, encoder, options: ImageFeatureOptions) -> np.ndarray:
    """Decodes every episode of one camera once and encodes (or downsamples) it in batches."""
    device = torch.device(options.device)
    use_half = device.type == "cuda"
    out: list[np.ndarray] = []
    total = len(source.episode_index)
    bar = tqdm(total=total, desc=f"Embedding {key} ({kind})", unit="frame", disable=not options.progress)
    t_decode = t_encode = 0.0
    for ep in source.episodes:
        start = source.row_of_episode_start[ep]
        rows = slice(start, start + source.episode_lengths[ep])
        t0 = time.perf_counter()
        for frames in iter_episode_frames(source.dataset, key, ep, rows):
            t1 = time.perf_counter()
            t_decode += t1 - t0
            for i in range(0, len(frames), options.batch_size):
                batch = frames[i : i + options.batch_size].to(device, non_blocking=True).float()
                if kind == "scratch":
                    small = F.interpolate(
                        batch,
                        size=(options.scratch_size,) * 2,
                        mode="bilinear",
                        antialias=True,
                        align_corners=False,
                    )
                    out.append(small.round().clamp(0, 255).to(torch.uint8).cpu().numpy())
                else:
                    with torch.autocast("cuda", dtype=torch.float16, enabled=use_half):
                        out.append(encoder(batch).float().cpu().numpy())
            bar.update(len(frames))
            t0 = time.perf_counter()
            t_encode += t0 - t1
    bar.close()
    options.stats.setdefault("decode_s", 0.0)
    options.stats.setdefault("encode_s", 0.0)
    options.stats["decode_s"] += t_decode
    options.stats["encode_s"] += t_encode
    array = np.concatenate(out) if out else np.zeros((0,), np.float32)
    if len(array) != total:
        raise SBRError(
            f"Decoded {len(array)} frames of {key} where the dataset has {total}; the videos may be "
            "corrupt or out of sync with the data files."
        )
    if kind != "scratch" and not np.isfinite(array).all():
        raise SBRError(f"The {kind} features of {key} hold NaN or inf; check the weights file.")
    return array


def camera_arrays(source: SourceData, options: ImageFeatureOptions) -> tuple[str, dict[str, np.ndarray]]:
    """Per-camera arrays for every frame of ``source``, from the cache when possible.

    Returns:
        The kind used and ``{camera key: array}``: float32 ``(N, D)`` features for pretrained encoders,
        uint8 ``(N, 3, s, s)`` frames for ``scratch``; empty for ``none``.
    """
    kind, keys = resolve_kind(options, source.dataset)
    if kind == "none":
        return kind, {}
    weights_id, weights_path = _weights_identity(kind, options)
    cache = FeatureCache(options.cache_dir or default_cache_dir())
    encoder = None
    arrays: dict[str, np.ndarray] = {}
    for key in keys:
        shape = source.dataset.meta.features[key]["shape"]
        fields = {
            "dataset": _dataset_fingerprint(source.dataset, key),
            "camera": key,
            "encoder": kind,
            "weights": weights_id,
            "resolution": options.scratch_size if kind == "scratch" else 224,
            "source_shape": list(shape),
            "frames": int(len(source.episode_index)),
        }
        entry = cache_key(fields)
        cached = cache.load(entry)
        if cached is not None:
            options.stats["cache_hits"] = options.stats.get("cache_hits", 0) + 1
            arrays[key] = cached
            continue
        options.stats["cache_misses"] = options.stats.get("cache_misses", 0) + 1
        if encoder is None and kind != "scratch":
            encoder = _load_encoder(kind, options, weights_path).to(options.device)
        arrays[key] = _extract(source, key, kind, encoder, options)
        cache.save(entry, arrays[key], fields)
    return kind, arrays
