"""Pre- and post-processors of the ``act_sbr`` policy: exactly those of LeRobot's ACT."""

from __future__ import annotations

from typing import Any

import torch
from lerobot.policies.act.processor_act import make_act_pre_post_processors
from lerobot.processor import PolicyAction, PolicyProcessorPipeline

from .configuration_act_sbr import ActSbrConfig


def make_act_sbr_pre_post_processors(
    config: ActSbrConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """Builds the pre- and post-processing pipelines of ``act_sbr`` (LeRobot's ACT pipelines).

    Args:
        config: The policy configuration.
        dataset_stats: Dataset statistics for normalisation.

    Returns:
        The pre-processor and the post-processor.
    """
    return make_act_pre_post_processors(config, dataset_stats)
