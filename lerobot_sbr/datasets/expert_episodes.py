"""Choosing the expert episodes of a dataset read for retrieval: by index, by task string, or by a per-frame
success feature at each episode's last frame. A bad value is a :class:`ParameterError` naming the parameter
(``episodes``, ``task``, ``success_key``); the command layer words it with the flag that gave it."""

from __future__ import annotations

import numpy as np

from lerobot_sbr.datasets.reading import DEFAULT_KEYS, SourceData, column
from lerobot_sbr.episode_ranges import expand_ranges, parse_ranges
from lerobot_sbr.errors import ParameterError, SBRError


def parse_episode_list(text: str, available: set[int] | None = None) -> list[int]:
    """Parses an episode list (``"0-19,25"``) into sorted indices.

    Args:
        text: The list.
        available: The dataset's episodes; a huge range is clipped to them before it is expanded.

    Raises:
        ParameterError: For ``episodes``: the list is malformed.
    """
    try:
        return expand_ranges(parse_ranges(text, "episode list"), available)
    except SBRError as e:
        raise ParameterError("episodes", str(e)) from e


def select_expert_episodes(
    source: SourceData,
    episodes: str | None = None,
    task: str | None = None,
    success_key: str | None = None,
) -> list[int]:
    """Returns the expert episodes of ``source`` chosen by exactly one rule (an expert dataset is handled
    by the caller).

    Raises:
        ParameterError: For the rule's parameter (``episodes``, ``task``, ``success_key``): it selects
            nothing, or names what the dataset does not have.
    """
    chosen = [x is not None for x in (episodes, task, success_key)]
    if sum(chosen) != 1:
        raise SBRError("Choose the expert episodes by exactly one rule: episodes, task or success_key.")
    available = set(source.episodes)
    if episodes is not None:
        selected = parse_episode_list(episodes, available)
        unknown = [e for e in selected if e not in available]
        if unknown:
            raise ParameterError(
                "episodes",
                f"names episode(s) {unknown[:10]} that the dataset does not have; it has episodes "
                f"{min(available)}-{max(available)} ({len(available)} in all).",
            )
        return selected
    if task is not None:
        selected = [ep for ep in source.episodes if task in source.episode_tasks.get(ep, [])]
        if not selected:
            all_tasks = sorted({t for ts in source.episode_tasks.values() for t in ts})
            raise ParameterError(
                "task", f"No episode has the task {task!r}; the dataset's tasks are {all_tasks[:20]}."
            )
        return selected
    features = source.dataset.meta.features
    if success_key not in features:
        raise ParameterError(
            "success_key",
            f"{success_key!r} is not a feature of the dataset; it has "
            f"{sorted(k for k in features if k not in DEFAULT_KEYS)}.",
        )
    if not _is_boolean_feature(source, success_key):
        raise ParameterError(
            "success_key",
            f"{success_key!r} is not a per-frame boolean feature (dtype "
            f"{features[success_key].get('dtype')}, shape {list(features[success_key].get('shape', []))}); "
            f"the dataset's boolean features are {_boolean_features(source) or 'none'}.",
        )
    n = len(source.episode_index)
    values = column(source.dataset.hf_dataset, success_key, n)[:, 0]
    selected = []
    for ep in source.episodes:
        last_row = source.row_of_episode_start[ep] + source.episode_lengths[ep] - 1
        if bool(values[last_row]):
            selected.append(ep)
    if not selected:
        raise ParameterError(
            "success_key",
            f"No episode ends with a true {success_key!r}, so no expert episode was selected. Pick the "
            "experts by episode or by task instead.",
        )
    return selected


def _is_boolean_feature(source: SourceData, key: str) -> bool:
    """Whether ``key`` is one value per frame that is a bool, or an integer that is only ever 0 or 1."""
    ft = source.dataset.meta.features[key]
    if int(np.prod(ft.get("shape") or [1])) != 1 or key in DEFAULT_KEYS:
        return False
    if ft.get("dtype") == "bool":
        return True
    if ft.get("dtype") not in ("int8", "int16", "int32", "int64", "uint8"):
        return False
    values = column(source.dataset.hf_dataset, key, len(source.episode_index))
    return bool(np.isin(values, (0, 1)).all())


def _boolean_features(source: SourceData) -> list[str]:
    return sorted(k for k in source.dataset.meta.features if _is_boolean_feature(source, k))
