"""An on-disk cache of trained world models' embeddings, so a second run on the same inputs (a ``--dry-run``
δ sweep after a run) trains nothing.

An entry is keyed by everything the embedding depends on: a hash of the standardised states, actions,
episode ids and scratch camera frames, the encoder mode, the world-model config (seed included), the device
type and the library versions. It holds the embedding of every row (through :class:`FeatureCache`, which
writes atomically and checks a checksum on load) and the training log beside it. Training is deterministic
for one seed, so a hit gives what training again would.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from lerobot_sbr import __version__
from lerobot_sbr.datasets.feature_cache import FeatureCache, cache_key, default_cache_dir
from lerobot_sbr.engine.world_model_training import EncoderMode, TrainingLog, WorldModelConfig, embed
from lerobot_sbr.errors import SBRError
from lerobot_sbr.retrieve.input_errors import CACHE_FLAGS, flags_for

logger = logging.getLogger(__name__)

# Bump when training changes in a way the config does not show, so older entries are not served.
WORLD_MODEL_CACHE_VERSION = 2  # 2: the fused image loss and channels-last convolutions (float-level changes)
SUBFOLDER = "world_models"


def world_model_cache_dir(cache_dir: str | Path | None) -> Path:
    """Where world models are cached: ``world_models/`` inside ``--cache-dir``, or beside the default
    feature cache (``$HF_LEROBOT_HOME/.sbr_cache/world_models``)."""
    return Path(cache_dir) / SUBFOLDER if cache_dir else default_cache_dir().parent / SUBFOLDER


def arrays_digest(*arrays: np.ndarray | None) -> str:
    """sha256 of the arrays' dtypes, shapes and bytes, in order (None counts as an absent array)."""
    h = hashlib.sha256()
    for array in arrays:
        if array is None:
            h.update(b"none;")
            continue
        array = np.ascontiguousarray(array)
        h.update(f"{array.dtype.str}{array.shape};".encode())
        h.update(memoryview(array).cast("B"))
    return h.hexdigest()


@dataclass(frozen=True)
class EmbeddingRequest:
    """One embedding of rows by a trained (or no) encoder: what a cache entry is keyed by.

    Attributes:
        states: Standardised states, (N, S).
        actions: Standardised actions, (N, A).
        episode_index: Episode id of every row, (N,).
        mode: The encoder mode (``world_model``, ``autoencoder`` or ``none``).
        config: The world-model config, its seed included.
        device: The torch device training runs on (its type is part of the key).
        images: uint8 scratch camera frames of every row, or None.
    """

    states: np.ndarray
    actions: np.ndarray
    episode_index: np.ndarray
    mode: EncoderMode
    config: WorldModelConfig
    device: str = "cpu"
    images: np.ndarray | None = None

    def embed(self, progress: bool) -> tuple[np.ndarray, TrainingLog | None]:
        """:func:`~lerobot_sbr.engine.world_model_training.embed` of the request (no cache)."""
        latents, _, log = embed(
            self.states,
            self.actions,
            self.episode_index,
            self.mode,
            self.config,
            self.device,
            progress,
            self.images,
        )
        return latents, log


def entry_fields(request: EmbeddingRequest) -> dict:
    """The identity of one cached world model: its inputs (hashed), mode, config, device type, versions."""
    return {
        "kind": "world_model_embedding",
        "version": WORLD_MODEL_CACHE_VERSION,
        "inputs": arrays_digest(
            np.asarray(request.states, dtype=np.float32),
            np.asarray(request.actions, dtype=np.float32),
            np.asarray(request.episode_index, dtype=np.int64),
            None if request.images is None else np.asarray(request.images),
        ),
        "mode": request.mode,
        "config": asdict(request.config),
        "device": torch.device(request.device).type,
        "lerobot_sbr": __version__,
        "torch": torch.__version__,
    }


def cached_embed(
    request: EmbeddingRequest, cache_dir: str | Path | None, progress: bool = False
) -> tuple[np.ndarray, TrainingLog | None, bool]:
    """:meth:`EmbeddingRequest.embed` through the cache in ``cache_dir`` (:func:`world_model_cache_dir`;
    mode ``none`` trains nothing and is not cached).

    Returns:
        The embedding of every row, the training log (None for mode ``none``) and whether it came from the
        cache.
    """
    if request.mode == "none":
        latents, log = request.embed(progress)
        return latents, log, False
    with flags_for(CACHE_FLAGS):
        cache = FeatureCache(world_model_cache_dir(cache_dir))
    fields = entry_fields(request)
    hit = _load(cache, fields, len(request.states))
    if hit is not None:
        logger.info("World model found in the cache %s: not trained again.", cache.root)
        hit[1].cached = True
        return hit[0], hit[1], True
    latents, log = request.embed(progress)
    with flags_for(CACHE_FLAGS):
        _save(cache, fields, latents, log)
    return latents, log, False


def _log_path(cache: FeatureCache, fields: dict) -> Path:
    return cache.root / f"{cache_key(fields)}.training.json"


def _load(cache: FeatureCache, fields: dict, rows: int) -> tuple[np.ndarray, TrainingLog] | None:
    """The cached embedding and log, or None when missing, incomplete or corrupt."""
    latents = cache.load(fields)
    path = _log_path(cache, fields)
    if latents is None or len(latents) != rows or not path.exists():
        return None
    try:
        return latents, TrainingLog(**json.loads(path.read_text()))
    except (OSError, ValueError, TypeError) as e:
        logger.warning("World-model cache entry %s is unreadable (%s); training again.", path, e)
        return None


def _save(cache: FeatureCache, fields: dict, latents: np.ndarray, log: TrainingLog) -> None:
    """Writes the log (atomically), then the embedding: an entry is only whole once the embedding is."""
    path = _log_path(cache, fields)
    tmp = path.with_name(f"{path.name}.tmp-{os.getpid()}")
    try:
        cache.root.mkdir(parents=True, exist_ok=True)
        tmp.write_text(json.dumps(asdict(log)))
        os.replace(tmp, path)
        cache.save(fields, np.ascontiguousarray(latents, dtype=np.float32))
    except (OSError, SBRError) as e:
        tmp.unlink(missing_ok=True)
        logger.warning("Cannot write the world-model cache entry %s (%s); a next run trains again.", path, e)
