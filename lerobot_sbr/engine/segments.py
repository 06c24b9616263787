"""Grouping retrieved frames into segments with context padding (method.md, "Output")."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from lerobot_sbr.constants import CONTEXT_STEP, NOT_RETRIEVED
from lerobot_sbr.engine.search import step_weights


@dataclass(frozen=True)
class Segment:
    """One retrieved segment of a source episode; frame bounds are inclusive, in source frame indices.

    Attributes:
        source_episode: Episode index in the source dataset.
        first_retrieved: First retrieved frame.
        last_retrieved: Last retrieved frame.
        start: First frame written, context included.
        end: Last frame written, context included.
        num_retrieved: Retrieved frames inside the segment (the rest have weight 0).
        steps: Sorted distinct retrieval steps inside the segment.
        source: The dataset of ``source_episode`` (index into the report's ``sources``; 0 the main one).
    """

    source_episode: int
    first_retrieved: int
    last_retrieved: int
    start: int
    end: int
    num_retrieved: int
    steps: tuple[int, ...]
    source: int = 0

    @property
    def length(self) -> int:
        """Frames written for this segment."""
        return self.end - self.start + 1

    def to_dict(self) -> dict:
        """Returns the segment as a JSON-serialisable dict."""
        d = asdict(self)
        d["steps"] = list(self.steps)
        return d


def group_segments(
    step: np.ndarray,
    episode_lengths: dict[int, int],
    episode_index: np.ndarray,
    frame_index: np.ndarray,
    context_before: int,
    context_after: int,
) -> list[Segment]:
    """Groups each episode's retrieved frames into padded segments.

    Retrieved frames whose padded spans would overlap or touch form one segment; the frames between them
    that were not retrieved stay in it with weight 0. Each segment is padded with up to ``context_before``
    frames before and ``context_after`` after, clipped to the episode.

    Args:
        step: Retrieval step per imperfect frame, ``NOT_RETRIEVED`` where none; shape (N_o,).
        episode_lengths: Number of frames of each source episode.
        episode_index: Source episode per imperfect frame.
        frame_index: Source frame index (within its episode) per imperfect frame.
        context_before: Context frames before (the policy's observation history minus one).
        context_after: Context frames after (the policy's action chunk minus one).

    Returns:
        Segments ordered by source episode and start frame.
    """
    if context_before < 0 or context_after < 0:
        raise ValueError("Context lengths must be >= 0.")
    step = np.asarray(step)
    episode_index = np.asarray(episode_index)
    frame_index = np.asarray(frame_index)
    segments: list[Segment] = []
    retrieved = np.flatnonzero(step != NOT_RETRIEVED)
    for ep in np.unique(episode_index[retrieved]):
        rows = retrieved[episode_index[retrieved] == ep]
        rows = rows[np.argsort(frame_index[rows])]
        frames = frame_index[rows]
        breaks = np.flatnonzero(np.diff(frames) > context_before + context_after + 1) + 1
        last_frame = episode_lengths[int(ep)] - 1
        for group in np.split(np.arange(len(rows)), breaks):
            first, last = int(frames[group[0]]), int(frames[group[-1]])
            segments.append(
                Segment(
                    source_episode=int(ep),
                    first_retrieved=first,
                    last_retrieved=last,
                    start=max(0, first - context_before),
                    end=min(last_frame, last + context_after),
                    num_retrieved=len(group),
                    steps=tuple(sorted({int(s) for s in step[rows[group]]})),
                )
            )
    return segments


def retrieved_runs(segments: list[Segment], step_by_frame: dict[int, dict[int, int]]) -> list[Segment]:
    """The segments cut down to their runs of consecutive retrieved frames: no context, no holes.

    Args:
        segments: Segments from :func:`group_segments`.
        step_by_frame: Per source episode, the retrieval step of each retrieved frame.

    Returns:
        One segment per run, in the order of ``segments``.
    """
    runs: list[Segment] = []
    for seg in segments:
        steps = step_by_frame[seg.source_episode]
        frames = np.array(sorted(f for f in steps if seg.first_retrieved <= f <= seg.last_retrieved))
        for run in np.split(frames, np.flatnonzero(np.diff(frames) > 1) + 1):
            first, last = int(run[0]), int(run[-1])
            runs.append(
                Segment(
                    seg.source_episode,
                    first,
                    last,
                    first,
                    last,
                    len(run),
                    tuple(sorted({steps[int(f)] for f in run})),
                )
            )
    return runs


def segment_frame_labels(
    segment: Segment, step_by_frame: dict[int, int], gamma: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-frame source frame, retrieval step and weight of a segment.

    Args:
        segment: The segment.
        step_by_frame: Retrieval step of each retrieved frame of the segment's episode.
        gamma: γ; a frame retrieved at step k weighs γ^k, context frames weigh 0.

    Returns:
        ``(source_frame, step, weight)`` arrays of length ``segment.length``; context frames have step
        ``CONTEXT_STEP``.
    """
    frames = np.arange(segment.start, segment.end + 1)
    steps = np.array([step_by_frame.get(int(f), CONTEXT_STEP) for f in frames], dtype=np.int64)
    weights = step_weights(steps, gamma)
    return frames, steps, weights
