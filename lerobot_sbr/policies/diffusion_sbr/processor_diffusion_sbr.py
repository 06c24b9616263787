"""Pre- and post-processors of the ``diffusion_sbr`` policy: exactly those of LeRobot's Diffusion Policy."""

from __future__ import annotations

from typing import Any

import torch
from lerobot.policies.diffusion.processor_diffusion import make_diffusion_pre_post_processors
from lerobot.processor import PolicyAction, PolicyProcessorPipeline

from .configuration_diffusion_sbr import DiffusionSbrConfig


def make_diffusion_sbr_pre_post_processors(
    config: DiffusionSbrConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """Builds the pre- and post-processing pipelines of ``diffusion_sbr`` (LeRobot's diffusion pipelines).

    Args:
        config: The policy configuration.
        dataset_stats: Dataset statistics for normalisation.

    Returns:
        The pre-processor and the post-processor.
    """
    return make_diffusion_pre_post_processors(config, dataset_stats)
