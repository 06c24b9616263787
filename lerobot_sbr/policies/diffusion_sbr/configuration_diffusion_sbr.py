"""Configuration of the ``diffusion_sbr`` policy: LeRobot's Diffusion Policy trained with SBR weights.

Importing this module registers the policy type ``diffusion_sbr`` with LeRobot
(``--policy.type=diffusion_sbr``). It imports no model code (nor ``diffusers``); LeRobot's factory imports
``modeling_diffusion_sbr`` (and ``processor_diffusion_sbr``) by naming convention when it builds the policy.
"""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.configs import PreTrainedConfig
from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig

from lerobot_sbr.constants import WEIGHT_KEY as SBR_WEIGHT_KEY

__all__ = ["SBR_WEIGHT_KEY", "DiffusionSbrConfig"]


@PreTrainedConfig.register_subclass("diffusion_sbr")
@dataclass
class DiffusionSbrConfig(DiffusionConfig):
    """Configuration of ``DiffusionSbrPolicy`` (in ``modeling_diffusion_sbr``).

    Every field of LeRobot's ``DiffusionConfig`` is kept (same defaults, same checkpoint ``config.json``
    apart from ``type`` and the fields below). When the training dataset has a ``sbr.weight`` column (what
    ``lerobot-sbr retrieve`` writes: 1 for expert frames, ``gamma**k`` for frames retrieved at step ``k``,
    0 for context frames kept only as observation history or action-chunk padding), the denoising loss of
    each frame is scaled by its weight and normalised by the batch's weights; a weight-0 frame contributes
    nothing. Padded action steps are left out of the loss when ``do_mask_loss_for_padding`` (as in
    LeRobot; it is off by default there, and here).

    Attributes:
        use_sbr_weights: Scale each frame's loss by its SBR weight when the dataset has the column.
        sbr_weight_key: Name of the weight column.
        sbr_weights_root: Root of the dataset to read the weights from; None uses the training dataset.
    """

    use_sbr_weights: bool = True
    sbr_weight_key: str = SBR_WEIGHT_KEY
    sbr_weights_root: str | None = None
