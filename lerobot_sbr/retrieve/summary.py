"""The text `lerobot-sbr retrieve` prints when a run ends (:func:`summary_lines`)."""

from __future__ import annotations

from lerobot_sbr.constants import REPORT_NAME, WEIGHTED_POLICIES
from lerobot_sbr.engine.weight_share import weight_share
from lerobot_sbr.retrieve.next_command import next_lines
from lerobot_sbr.retrieve.policy_context import UNWEIGHTED_TYPES
from lerobot_sbr.retrieve.retrieved_share import retrieved_share_lines


def weights_line(unweighted: bool) -> str:
    """Which policies train with ``sbr.weight``: for the summary and the dataset card."""
    types = ", ".join(WEIGHTED_POLICIES)
    if unweighted:
        return (
            f"Weights: written for {types}; this unweighted flavour holds no weight-0 frames, so any policy "
            "type trains on it."
        )
    return (
        f"Weights: {types} train with sbr.weight; other policy types ignore it and would train on the "
        "weight-0 context frames too (retrieve with --output.for_unweighted_policy=true for them)."
    )


def _delta_choice_lines(selection: dict | None) -> list[str]:
    """What the automatic δ compared and chose (nothing for a fixed δ)."""
    if not selection:
        return []
    scores = ", ".join(f"{d}: {v:.4g}" for d, v in selection["scores"].items())
    return [
        f"auto δ ({selection['criterion']}, held-out action MSE per candidate: {scores}) chose "
        f"δ={selection['delta']:g}."
    ]


def _output_lines(outcome) -> list[str]:
    """Where the output went, what it holds and the next command."""
    out = outcome.report["output"]
    segments = outcome.segments
    lines = [
        f"Segments: {len(segments)} from {len({(s.source, s.source_episode) for s in segments})} imperfect "
        "episodes."
    ]
    by_source = outcome.report.get("retrieved_by_source", {})
    if len(by_source) > 1:
        counts = ", ".join(
            f"{name} {c['retrieved']} of {c['imperfect_frames']}" for name, c in by_source.items()
        )
        lines.append(f"Retrieved frames by dataset: {counts}")
    lines.append(
        f"Wrote {out['num_episodes']} episodes ({out['num_frames']} frames) to {outcome.output_root} "
        f"as {outcome.output_repo_id}; report: {outcome.output_root / REPORT_NAME}"
    )
    lines.append(weights_line(out.get("flavour") == "unweighted"))
    lines.append(f"The retrieved frames carry {out['retrieved_weight_share']:.0%} of the total sbr.weight.")
    policy = outcome.report["parameters"].get("policy", "baku_sbr")
    if out.get("flavour") == "unweighted":
        policy = UNWEIGHTED_TYPES[policy]
    lines += next_lines(outcome.output_repo_id, outcome.output_root, policy)
    return lines


def unused_camera_lines(image_features: dict) -> list[str]:
    """One line naming the cameras the search left out, and why (nothing when it used every one)."""
    unused = image_features.get("not_used") or {}
    if not unused:
        return []
    used = ", ".join(image_features.get("cameras") or []) or "none"
    listed = "; ".join(f"{key} ({why})" for key, why in unused.items())
    return [f"Cameras not used by the search (used: {used}): {listed}. The output still holds them."]


def summary_lines(outcome) -> list[str]:
    """A human-readable summary of a run (a dry run: one row per δ).

    Args:
        outcome: The :class:`~lerobot_sbr.retrieve.pipeline.RetrieveOutcome`.
    """
    lines = [
        f"Expert: {outcome.num_expert_episodes} episodes, {outcome.num_expert_frames} frames; imperfect: "
        f"{outcome.num_imperfect_frames} frames."
    ]
    lines += unused_camera_lines(outcome.report.image_features or {})
    lines += _delta_choice_lines(outcome.report.delta_selection)
    lines.append(
        f"{'delta':>7} {'radius':>10} {'expert-like':>11} {'total':>7} {'weight share':>12}  "
        "retrieved per step"
    )
    for run, weight in zip(outcome.runs, outcome.weights, strict=True):
        r = run.result
        share = weight_share(weight, outcome.num_expert_frames)
        lines.append(
            f"{run.delta:>7} {r.radius:>10.4g} {int(r.expert_like.sum()):>11d} {r.num_retrieved:>7d} "
            f"{share:>12.0%}  {r.counts}"
        )
    lines += retrieved_share_lines(outcome)
    if outcome.output_root is not None:
        lines += _output_lines(outcome)
    return lines
