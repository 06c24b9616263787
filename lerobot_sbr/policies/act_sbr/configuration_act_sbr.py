"""Configuration of the ``act_sbr`` policy: LeRobot's ACT trained with per-frame SBR weights.

Importing this module registers the policy type ``act_sbr`` with LeRobot (``--policy.type=act_sbr``). It
imports no model code; LeRobot's factory imports ``modeling_act_sbr`` (and ``processor_act_sbr``) by naming
convention when it builds the policy.
"""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.configs import PreTrainedConfig
from lerobot.policies.act.configuration_act import ACTConfig

from lerobot_sbr.constants import WEIGHT_KEY as SBR_WEIGHT_KEY

__all__ = ["SBR_WEIGHT_KEY", "ActSbrConfig"]


@PreTrainedConfig.register_subclass("act_sbr")
@dataclass
class ActSbrConfig(ACTConfig):
    """Configuration of :class:`~lerobot_sbr.policies.act_sbr.modeling_act_sbr.ActSbrPolicy`.

    Every field of LeRobot's ``ACTConfig`` is kept (same defaults, same checkpoint ``config.json`` apart
    from ``type`` and the fields below). When the training dataset has a ``sbr.weight`` column (what
    ``lerobot-sbr retrieve`` writes: 1 for expert frames, ``gamma**k`` for frames retrieved at step ``k``,
    0 for context frames kept only as observation history or action-chunk padding), the loss of each frame
    is scaled by its weight and normalised by the batch's weights; a weight-0 frame contributes nothing.

    Attributes:
        use_sbr_weights: Scale each frame's loss by its SBR weight when the dataset has the column.
        sbr_weight_key: Name of the weight column.
        sbr_weights_root: Root of the dataset to read the weights from; None uses the training dataset.
    """

    use_sbr_weights: bool = True
    sbr_weight_key: str = SBR_WEIGHT_KEY
    sbr_weights_root: str | None = None
