"""The computing stages of `lerobot-sbr retrieve` after the load: embed the rows (:func:`handle_embed`),
choose δ from the data when asked (:func:`handle_delta_choice`) and select the frames for one δ
(:func:`handle_search`). Each takes only the part of the config it uses and returns a value."""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

import numpy as np

from lerobot_sbr.engine.delta_selection import AutoDeltaConfig, DeltaChoice, choose_by_holdout
from lerobot_sbr.engine.ilid import ilid_select
from lerobot_sbr.engine.search import SearchConfig, SearchResult, backward_search
from lerobot_sbr.engine.world_model_training import TrainingLog
from lerobot_sbr.errors import SBRError
from lerobot_sbr.retrieve.config import EncoderConfig, IlidMethod, MethodConfig, NoEncoder
from lerobot_sbr.retrieve.pool import Pool
from lerobot_sbr.retrieve.world_model_cache import EmbeddingRequest, cached_embed

logger = logging.getLogger(__name__)


@dataclass
class DeltaRun:
    """The selection for one δ: the δ it ran with (chosen or given) and the search result."""

    delta: float
    result: SearchResult


def handle_embed(
    pool: Pool,
    encoder: EncoderConfig,
    method: MethodConfig,
    seed: int,
    device: str,
    progress: bool,
    cache_dir: str | None = None,
) -> tuple[np.ndarray, TrainingLog | None]:
    """Standardises the states and actions and embeds every row: the encoder's latents for SBR, the
    standardised states themselves for ILID. A trained encoder is cached beside the camera features
    (``cache_dir``, :mod:`~lerobot_sbr.retrieve.world_model_cache`), so a run on the same rows and config
    (a dry run after a run) trains nothing.

    Returns:
        The embedding of every row, (N, D), and the encoder's training log (None without training).
    """
    states, actions = pool.standardized
    if isinstance(method, IlidMethod):
        if pool.images is not None:
            raise SBRError(
                "--method.type=ilid classifies state vectors; use --camera_features.type=r3m18, resnet18 "
                "or none."
            )
        return states, None
    if isinstance(encoder, NoEncoder) and pool.images is not None:
        raise SBRError(
            "--encoder.type=none searches on the raw states, which cannot hold scratch image features; use "
            "--encoder.type=world_model or autoencoder, or --camera_features.type=r3m18, resnet18 or none."
        )
    request = EmbeddingRequest(
        states, actions, pool.training_episodes, encoder.type, encoder.world_model(seed), device, pool.images
    )
    latents, training, _ = cached_embed(request, cache_dir, progress)
    return latents, training


def handle_delta_choice(pool: Pool, latents: np.ndarray, search: SearchConfig, seed: int) -> DeltaChoice:
    """δ chosen from the data alone (``experimental.auto_delta``): the candidate whose experts + retrieved
    frames best predict held-out experts' actions (:mod:`lerobot_sbr.engine.delta_selection`)."""
    e, o = pool.expert_rows, pool.imperfect_rows
    config = AutoDeltaConfig(seed=seed)
    states, actions = pool.standardized
    choice = choose_by_holdout(
        (latents[e], latents[o]),
        (states[e], states[o]),
        (actions[e], actions[o]),
        (pool.training_episodes[e], pool.training_episodes[o]),
        dataclasses.replace(search, delta=config.candidates[0]),
        config,
    )
    logger.info("auto δ (%s): δ = %g", choice.criterion, choice.delta)
    return choice


def handle_search(
    pool: Pool, latents: np.ndarray, search: SearchConfig, method: MethodConfig, seed: int, progress: bool
) -> SearchResult:
    """The backward search at ``search.delta`` (or the ILID selection, in which δ plays no part: its
    threshold is the method's) from the expert rows through the imperfect ones."""
    expert = latents[pool.expert_rows]
    imperfect = latents[pool.imperfect_rows]
    episodes = pool.training_episodes[pool.imperfect_rows]
    if isinstance(method, IlidMethod):
        return ilid_select(expert, imperfect, episodes, method.ilid_config(search, seed), progress)
    return backward_search(expert, imperfect, episodes, search)
