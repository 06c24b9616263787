"""What the output dataset holds beside the experts, planned from one search result without changing it:
the retrieved segments with their context padding, each retrieved frame's step, and the weights the frames
are written with (:func:`plan_output`), then the output episodes themselves (:func:`output_episodes`)."""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

import numpy as np

from lerobot_sbr.constants import EXPERT_STEP
from lerobot_sbr.datasets.writing import OutputEpisode
from lerobot_sbr.engine.action_agreement import action_agreement
from lerobot_sbr.engine.search import SearchResult
from lerobot_sbr.engine.segments import Segment, group_segments, retrieved_runs, segment_frame_labels
from lerobot_sbr.errors import SBRError
from lerobot_sbr.retrieve.config import OutputConfig
from lerobot_sbr.retrieve.input_errors import flags_for
from lerobot_sbr.retrieve.output_order import order_output_episodes
from lerobot_sbr.retrieve.pool import Pool

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class OutputPlan:
    """One δ's output beside the experts.

    Attributes:
        segments: The retrieved segments with their context padding (split at holes for an unweighted
            policy), numbered by training episode.
        step_by_frame: Each retrieved frame's step, by training episode and frame.
        weight: The imperfect frames' weights as written (the search's γ^step, times the action agreement
            when it is on); a new array, one per imperfect row.
    """

    segments: list[Segment]
    step_by_frame: dict[int, dict[int, int]]
    weight: np.ndarray


def agreement_weight(pool: Pool, weight: np.ndarray) -> np.ndarray:
    """``weight`` times each imperfect frame's action agreement with a ridge fit of the experts
    (``experimental.action_agreement``); a new array."""
    states, actions = pool.standardized
    e, rows = pool.expert_rows, pool.imperfect_rows
    with flags_for({"action_agreement": "experimental.action_agreement"}):
        factor = action_agreement(states[e], actions[e], states[rows], actions[rows])
    kept = factor[weight > 0]
    logger.info(
        "action agreement: retrieved frames keep %.0f%% of their weight on average (median factor %.2f)",
        100 * float(kept.mean()) if len(kept) else 0.0,
        float(np.median(kept)) if len(kept) else 0.0,
    )
    return (weight * factor).astype(np.float32)


def plan_output(pool: Pool, result: SearchResult, output: OutputConfig, agreement: bool) -> OutputPlan:
    """The plan of one δ's output; ``result`` is left as it is.

    Args:
        pool: The rows of the run.
        result: The search result (its steps and weights).
        output: Context padding and whether the output is for an unweighted policy.
        agreement: Whether the weights are multiplied by the action agreement.
    """
    rows = pool.imperfect_rows
    episode, frame = pool.training_episodes[rows], pool.frame_index[rows]
    segments = group_segments(
        result.step, pool.numbered_lengths, episode, frame, output.context_before, output.context_after
    )
    step_by_frame: dict[int, dict[int, int]] = {}
    for row in np.flatnonzero(result.retrieved):
        step_by_frame.setdefault(int(episode[row]), {})[int(frame[row])] = int(result.step[row])
    if output.for_unweighted_policy:
        padded_frames = sum(seg.length for seg in segments)
        segments = retrieved_runs(segments, step_by_frame)
        logger.info(
            "for_unweighted_policy: %d context frame(s) left out, %d segment(s) after splitting at holes",
            padded_frames - sum(seg.length for seg in segments),
            len(segments),
        )
    weight = agreement_weight(pool, result.weight) if agreement else result.weight.copy()
    return OutputPlan(segments, step_by_frame, weight)


def check_retrieved(result: SearchResult, delta: float, ilid_threshold: float | None) -> None:
    """Raises :class:`SBRError` with what to change when the search retrieved nothing to write.

    Args:
        result: The search result.
        delta: The δ it ran with.
        ilid_threshold: The ILID baseline's threshold when it made the selection, else None.
    """
    if result.num_retrieved > 0:
        return
    if ilid_threshold is not None:
        raise SBRError(
            f"--method.type=ilid selects nothing: {int(result.expert_like.sum())} imperfect frame(s) score "
            f"above --method.threshold {ilid_threshold} (highest score {result.d_max:.3g}). Lower the "
            "threshold."
        )
    raise SBRError(
        f"δ={delta} retrieves nothing: {int(result.expert_like.sum())} imperfect frame(s) are within the "
        f"radius {result.radius:.4g} of the expert states, and none of them has a predecessor that is not "
        "itself that close. Lower --search.delta (--delta), or compare values first with "
        "`lerobot-sbr retrieve ... --dry-run --delta 0.9 0.95 0.98`; if every imperfect episode starts "
        "expert-like, there is nothing before them to retrieve."
    )


def _expert_output_episodes(pool: Pool) -> list[OutputEpisode]:
    """One output episode per expert episode: the whole episode at weight 1."""
    episodes = []
    for ep in pool.expert_episodes:
        n = pool.experts.episode_lengths[ep]
        steps, weights = np.full(n, EXPERT_STEP, np.int64), np.ones(n, np.float32)
        name = pool.source_names[pool.expert_source]
        episodes.append(
            OutputEpisode(pool.experts, name, ep, 0, n - 1, steps, weights, "expert", pool.expert_source)
        )
    return episodes


def _per_episode_frames(
    episode: np.ndarray, frame: np.ndarray, values: np.ndarray, lengths: dict[int, int]
) -> dict[int, np.ndarray]:
    """``values`` (one per row) laid out per episode by frame index (0 where an episode has no row)."""
    out: dict[int, np.ndarray] = {}
    for ep in np.unique(episode):
        frames = np.zeros(lengths[int(ep)], np.float32)
        frames[frame[episode == ep]] = values[episode == ep]
        out[int(ep)] = frames
    return out


def output_episodes(pool: Pool, plan: OutputPlan, gamma: float) -> tuple[list[OutputEpisode], list[Segment]]:
    """The episodes to write: every expert episode whole (weight 1) and each planned segment with its
    context padding (weights from the plan, 0 for context), interleaved by :func:`order_output_episodes`
    so a fractional split keeps both kinds.

    Returns:
        The output episodes in order and the retrieved segments (one output episode each; ``source`` and
        ``source_episode`` say which dataset and episode it comes from).
    """
    rows = pool.imperfect_rows
    episode, frame = pool.training_episodes[rows], pool.frame_index[rows]
    episodes = _expert_output_episodes(pool)
    weight_by_frame = _per_episode_frames(episode, frame, plan.weight, pool.numbered_lengths)
    by_source = []
    for seg in plan.segments:
        _, steps, _ = segment_frame_labels(seg, plan.step_by_frame[seg.source_episode], gamma)
        weights = np.where(steps >= 0, weight_by_frame[seg.source_episode][seg.start : seg.end + 1], 0.0)
        source, ep = pool.split_episode(seg.source_episode)
        episodes.append(
            OutputEpisode(
                pool.sources[source],
                pool.source_names[source],
                ep,
                seg.start,
                seg.end,
                steps,
                weights,
                "retrieved",
                source,
            )
        )
        by_source.append(dataclasses.replace(seg, source=source, source_episode=ep))
    return order_output_episodes(episodes), by_source
