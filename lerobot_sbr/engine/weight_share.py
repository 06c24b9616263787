"""A cap on the retrieved frames' share of the training loss (``--max-retrieved-share``).

A departure from the paper, label-free: the policy's loss is the ``sbr.weight``-weighted mean over its
batches, so when the search retrieves many frames their γ^k weights can outweigh the expert frames (weight 1
each) and the policy learns mostly from imperfect data. Scaling every retrieved weight by one factor keeps
their order (γ^k and any ``--action-agreement`` factor) and bounds their share of the total weight.
"""

from __future__ import annotations

import numpy as np

from lerobot_sbr.errors import ParameterError


def retrieved_share(retrieved_weight: float, expert_weight: float) -> float:
    """The retrieved frames' fraction of the total weight (0 when there is no weight at all)."""
    total = retrieved_weight + expert_weight
    return retrieved_weight / total if total > 0 else 0.0


def weight_share(weight: np.ndarray, num_expert_frames: int) -> float:
    """:func:`retrieved_share` of a search's retrieved weights beside expert frames of weight 1 each."""
    return retrieved_share(float(np.asarray(weight).sum(dtype=np.float64)), float(num_expert_frames))


def check_max_share(max_share: float) -> None:
    """Raises :class:`ParameterError` (``max_retrieved_share``) unless ``max_share`` is in (0, 1]."""
    if not 0 < max_share <= 1:
        raise ParameterError(
            "max_retrieved_share",
            f"max_retrieved_share must be in (0, 1], got {max_share}; 1 keeps the paper's weights, 0.5 lets "
            "the retrieved frames weigh at most as much as the experts.",
        )


def cap_retrieved_share(
    weight: np.ndarray, expert_weight: float, max_share: float
) -> tuple[np.ndarray, float]:
    """Scales ``weight`` so that its sum is at most ``max_share`` of the total with ``expert_weight``.

    Args:
        weight: The retrieved frames' weights (0 for frames not retrieved), any shape.
        expert_weight: The expert frames' total weight (their number, at weight 1 each).
        max_share: The largest share of the total weight the retrieved frames may carry, in (0, 1]; 1 leaves
            the weights as they are.

    Returns:
        The weights (float32) and the factor they were multiplied by (1 when the share was within the cap).

    Raises:
        ParameterError: ``max_share`` outside (0, 1].
    """
    check_max_share(max_share)
    weight = np.asarray(weight, np.float32)
    retrieved = float(weight.sum(dtype=np.float64))
    if max_share == 1 or retrieved_share(retrieved, expert_weight) <= max_share:
        return weight, 1.0
    factor = max_share * expert_weight / ((1 - max_share) * retrieved)
    return (weight * factor).astype(np.float32), factor
