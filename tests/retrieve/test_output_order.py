"""The order of an output's episodes: LeRobot's fractional splits keep experts and retrieved segments."""

from __future__ import annotations

from dataclasses import dataclass

import pytest
from conftest import toy_episodes, write_dataset
from hypothesis import given, settings
from hypothesis import strategies as st

from lerobot_sbr.retrieve.output_order import (
    min_part_with_both_kinds,
    order_output_episodes,
    output_episode_numbers,
)
from lerobot_sbr.sim.toy_reach import toy_features


@dataclass
class Episode:
    kind: str
    index: int


def _episodes(n_expert: int, n_retrieved: int) -> list[Episode]:
    experts = [Episode("expert", i) for i in range(n_expert)]
    return experts + [Episode("retrieved", i) for i in range(n_retrieved)]


def _split_parts(total: int, fractions: list[float]) -> list[range]:
    """What ``lerobot.datasets.dataset_tools.split_dataset`` does with fractions (contiguous runs)."""
    parts, start = [], 0
    for i, fraction in enumerate(fractions):
        size = int(total * fraction)
        if size == 0:
            continue
        end = total if i == len(fractions) - 1 else start + size
        parts.append(range(start, end))
        start = end
    return parts


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 40), st.integers(1, 120), st.floats(0.02, 0.98))
def test_every_large_enough_split_part_holds_both_kinds(n_expert, n_retrieved, fraction):
    ordered = order_output_episodes(_episodes(n_expert, n_retrieved))
    assert sorted((e.kind, e.index) for e in ordered) == sorted(
        (e.kind, e.index) for e in _episodes(n_expert, n_retrieved)
    )
    for kind in ("expert", "retrieved"):  # each kind keeps its own order
        indices = [e.index for e in ordered if e.kind == kind]
        assert indices == sorted(indices)
    need = min_part_with_both_kinds(n_expert, n_retrieved)
    for part in _split_parts(len(ordered), [1 - fraction, fraction]):
        if len(part) >= need:
            assert {ordered[i].kind for i in part} == {"expert", "retrieved"}


def test_output_episode_numbers_follow_the_order():
    ordered = order_output_episodes(_episodes(3, 9))
    experts, retrieved = output_episode_numbers(ordered)
    assert [ordered[i].index for i in experts] == [0, 1, 2]
    assert [ordered[i].index for i in retrieved] == list(range(9))
    assert sorted(experts + retrieved) == list(range(12))
    assert min_part_with_both_kinds(3, 9) == 4


def test_one_kind_only_keeps_the_order():
    episodes = _episodes(0, 5)
    assert order_output_episodes(episodes) == episodes
    with pytest.raises(ValueError):
        min_part_with_both_kinds(0, 5)


@pytest.mark.parametrize(
    "fractions", [{"train": 0.8, "val": 0.2}, {"train": 0.6, "val": 0.2, "test": 0.2}, {"a": 0.5, "b": 0.5}]
)
def test_lerobot_split_of_an_ordered_dataset_keeps_both_kinds(tmp_path, fractions):
    """A dataset written in this order (the task names the kind; 10 experts and 9 segments, like
    configs/retrieve/toy_reach.json), cut by LeRobot's own split_dataset."""
    from lerobot.datasets import LeRobotDataset
    from lerobot.datasets.dataset_tools import split_dataset

    n_expert, n_retrieved = 10, 9
    kinds = order_output_episodes(_episodes(n_expert, n_retrieved))
    arrays = toy_episodes(["expert"] * len(kinds), length=6)
    episodes = [(e.kind, a) for e, a in zip(kinds, arrays, strict=True)]
    root = write_dataset(tmp_path / "ordered", "test/ordered", toy_features(0), episodes)
    dataset = LeRobotDataset("test/ordered", root=root)
    parts = split_dataset(dataset, fractions, output_dir=tmp_path / "parts")
    need = min_part_with_both_kinds(n_expert, n_retrieved)
    assert min(len(p.meta.episodes) for p in parts.values()) >= need
    for part in parts.values():
        tasks = {t for ep in part.meta.episodes for t in ep["tasks"]}
        assert tasks == {"expert", "retrieved"}, (part.root, tasks)
