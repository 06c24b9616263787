"""Pre- and post-processors of the ``baku_sbr`` policy (LeRobot's default pipeline).

Pre-processing: rename, add a batch dimension, move to the policy's device, normalise states and actions
(mean/std by default; camera frames stay in [0, 1] and are normalised inside the policy, after
augmentation). Post-processing: unnormalise actions and move them to the CPU.
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline, make_default_pre_post_processors

from .configuration_baku_sbr import BakuSbrConfig


def make_baku_sbr_pre_post_processors(
    config: BakuSbrConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """Builds the pre- and post-processing pipelines of ``baku_sbr``.

    Args:
        config: The policy configuration (features and normalisation mapping).
        dataset_stats: Dataset statistics for normalisation.

    Returns:
        The pre-processor and the post-processor.
    """
    return make_default_pre_post_processors(config, dataset_stats, normalizer_device=config.device)
