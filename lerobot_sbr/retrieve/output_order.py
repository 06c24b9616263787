"""The order of the episodes of a retrieval output: experts spread evenly among the retrieved segments.

LeRobot's ``split_dataset`` (``lerobot-edit-dataset --operation.type split``) cuts fractional splits into
contiguous runs of episode indices (``int(total * fraction)`` episodes each, the last part takes the rest).
Written experts-first, a ``{"train": 0.8, "val": 0.2}`` split of an output puts every expert episode into
``train`` and none into ``val``. Spreading the less numerous kind evenly (Bresenham-style) through the
other makes every part of at least ``ceil(n / m)`` episodes hold both kinds, where ``n`` is the number of
episodes and ``m`` the count of the less numerous kind (:func:`min_part_with_both_kinds`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence


def is_expert_episode(episode) -> bool:
    """Whether an output episode (``OutputEpisode`` of ``lerobot_sbr.datasets.writing``) is an expert one."""
    return getattr(episode, "kind", None) == "expert"


def _spread_positions(count: int, total: int) -> list[int]:
    """``count`` positions in ``range(total)``, evenly spread (gaps differ by at most one)."""
    return [int((i + 0.5) * total / count) for i in range(count)]


def order_output_episodes[T](
    episodes: Sequence[T], is_expert: Callable[[T], bool] = is_expert_episode
) -> list[T]:
    """Interleaves expert episodes and retrieved segments so that contiguous splits keep both kinds.

    The less numerous kind is spread evenly through the other; each kind keeps its own order (experts by
    source episode, segments as the search grouped them), so the output is deterministic.

    Args:
        episodes: The output episodes, in any order (the pipeline builds experts first).
        is_expert: Tells an expert episode from a retrieved segment.

    Returns:
        The same episodes, reordered.
    """
    experts = [e for e in episodes if is_expert(e)]
    retrieved = [e for e in episodes if not is_expert(e)]
    if not experts or not retrieved:
        return list(episodes)
    few, many = (experts, retrieved) if len(experts) <= len(retrieved) else (retrieved, experts)
    total = len(episodes)
    slots = set(_spread_positions(len(few), total))
    few_iter, many_iter = iter(few), iter(many)
    return [next(few_iter) if i in slots else next(many_iter) for i in range(total)]


def output_episode_numbers[T](
    ordered: Sequence[T], is_expert: Callable[[T], bool] = is_expert_episode
) -> tuple[list[int], list[int]]:
    """Where each expert episode and each retrieved segment is in the output, in their own order.

    Args:
        ordered: The output episodes as written (see :func:`order_output_episodes`).
        is_expert: Tells an expert episode from a retrieved segment.

    Returns:
        The output episode index of the i-th expert episode, and of the i-th retrieved segment.
    """
    experts = [i for i, e in enumerate(ordered) if is_expert(e)]
    retrieved = [i for i, e in enumerate(ordered) if not is_expert(e)]
    return experts, retrieved


def min_part_with_both_kinds(num_experts: int, num_retrieved: int) -> int:
    """The fewest contiguous episodes of an ordered output that always hold both kinds.

    A fractional split part of at least this many episodes (``int(total * fraction)``) keeps experts and
    retrieved segments; smaller parts may hold only the more numerous kind.
    """
    few = min(num_experts, num_retrieved)
    if few == 0:
        raise ValueError("An output with only one kind of episode cannot hold both in a part.")
    return math.ceil((num_experts + num_retrieved) / few)
