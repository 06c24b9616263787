"""The episodes `lerobot-sbr inspect` logs: where each one's rows are and what its timelines are called."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lerobot_sbr.datasets.retrieval_output import EXPERT_SOURCE, MAIN_SOURCE
from lerobot_sbr.inspection.output import FrameTable, parse_episode_selection


@dataclass
class EpisodeView:
    """One logged episode: where its frames are and what its timelines are called."""

    source: int
    episode: int
    rows: np.ndarray  # rows of sbr_frames.npz, in frame order
    dataset_rows: slice  # rows of the source dataset
    is_expert: bool
    timeline: str
    from_output: bool = False  # an episode of the output itself (its side files are gone)
    dataset_name: str = ""  # the --episodes prefix of its dataset without ':' ("" main, "e" expert, "p1")

    @property
    def frame_timeline(self) -> str:
        """The frame-index timeline."""
        return f"{self.timeline}/frame"

    @property
    def time_timeline(self) -> str:
        """The time timeline (seconds from the dataset's timestamps)."""
        return f"{self.timeline}/time"

    @property
    def label(self) -> str:
        """How the text calls it (``episode 3``, ``expert-dataset episode 1``, ``p1 episode 4``)."""
        if self.from_output:
            return f"output episode {self.episode}"
        if self.source == MAIN_SOURCE:
            return f"episode {self.episode}"
        return f"{'expert-dataset' if self.dataset_name == 'e' else self.dataset_name} episode {self.episode}"


def timeline_name(
    source: int, episode: int, is_expert: bool, width: int, from_output: bool = False, dataset: str = ""
) -> str:
    """``ep005``, ``ep001_expert``, ``expert_ds_ep002`` for an episode of a separate expert dataset,
    ``p1_ep004`` for one of the first prior; ``out_ep003`` (``out_ep000_expert``) for an output episode when
    only the output's columns are left."""
    dataset = dataset or ("e" if source == EXPERT_SOURCE else "")  # the default prefixes: main, expert
    if from_output:
        return f"out_ep{episode:0{width}d}" + ("_expert" if is_expert else "")
    if dataset == "e":
        return f"expert_ds_ep{episode:0{width}d}"
    if dataset:
        return f"{dataset}_ep{episode:0{width}d}"
    return f"ep{episode:0{width}d}" + ("_expert" if is_expert else "")


def episode_views(
    table: FrameTable,
    sources: dict[int, object],
    selection: list[tuple[int, int]],
    from_output: bool = False,
    prefixes: dict[int, str] | None = None,
) -> list[EpisodeView]:
    """The logged episodes, with their rows in the arrays (or the output) and in their dataset.

    Args:
        prefixes: The ``--episodes`` prefix of each source index (``episode_names``); default main/expert.
    """
    width = max(3, len(str(int(table.episode.max()))) if len(table) else 3)
    prefixes = prefixes or {MAIN_SOURCE: "", EXPERT_SOURCE: "e"}
    views = []
    for source, episode in selection:
        rows = table.episode_rows(source, episode)
        start = sources[source].row_of_episode_start[episode]
        is_expert = bool(table.is_expert[rows].all())
        dataset = prefixes.get(source, "").rstrip(":")
        views.append(
            EpisodeView(
                source,
                episode,
                rows,
                slice(start, start + len(rows)),
                is_expert,
                timeline_name(source, episode, is_expert, width, from_output, dataset),
                from_output,
                dataset,
            )
        )
    return views


@dataclass(frozen=True)
class EpisodeSelection:
    """The episodes to log, and what the default left out.

    Attributes:
        chosen: ``(source, episode)`` pairs, sorted.
        left_out: Episodes not logged because of the default sample (0 when the episodes were named).
        left_out_frames: Their frames.
        sample: The sample size the default used (None when the episodes were named).
    """

    chosen: list[tuple[int, int]]
    left_out: int = 0
    left_out_frames: int = 0
    sample: int | None = None


def is_kept(table: FrameTable, source: int, episode: int) -> bool:
    """An expert episode, or one that something was retrieved from: what the default always logs."""
    rows = table.episode_rows(source, episode)
    return bool(table.is_expert[rows].all() or (table.step[rows] >= 0).any())


def default_selection(table: FrameTable, sample: int, seed: int) -> EpisodeSelection:
    """Every expert episode, every episode something was retrieved from, and ``sample`` of the others
    drawn with ``seed`` (the same draw on every run)."""
    available = table.episodes()
    kept = [ep for ep in available if is_kept(table, *ep)]
    others = [ep for ep in available if not is_kept(table, *ep)]
    picked = np.random.default_rng(seed).permutation(len(others))[:sample]
    drawn = {others[i] for i in picked}
    left = [ep for ep in others if ep not in drawn]
    frames = sum(len(table.episode_rows(*ep)) for ep in left)
    return EpisodeSelection(sorted(kept + list(drawn)), len(left), frames, sample)


def select_episodes(
    select: str | None, sample: int, seed: int, table: FrameTable, prefixes: dict[int, str]
) -> EpisodeSelection:
    """The episodes ``--episodes`` names (``all``: every one), or the default of :func:`default_selection`.

    Raises:
        SBRError: The list cannot be read or names episodes the output does not have.
    """
    if select is None:
        return default_selection(table, sample, seed)
    if select.strip().lower() == "all":
        return EpisodeSelection(table.episodes())
    return EpisodeSelection(parse_episode_selection(select, table, prefixes))
