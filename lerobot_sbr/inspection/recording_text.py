"""The Markdown of an `inspect` recording: the report tab, each episode's text and the segments' labels."""

from __future__ import annotations

import numpy as np

from lerobot_sbr.datasets.retrieval_output import (
    MAIN_SOURCE,
    expert_output_episode,
    segments_of,
    source_entries,
)
from lerobot_sbr.inspection.episodes import EpisodeView
from lerobot_sbr.inspection.latent_map import LatentMap
from lerobot_sbr.inspection.output import (
    CONTEXT,
    REACHED,
    REJECTED,
    RetrievalOutput,
    criterion_names,
    latent_name,
)


def segment_label(segment: dict) -> str:
    """The label of a segment in the lanes view (``p1 ep 4 ...`` for a segment of a prior)."""
    steps = segment.get("steps") or []
    step_text = f"step {steps[0]}" if len(steps) == 1 else f"steps {min(steps)}-{max(steps)}" if steps else ""
    name = segment.get("source_name", "main")
    dataset = "" if name == "main" else f"{name} "
    return (
        f"{dataset}ep {segment['source_episode']} frames {segment['start']}-{segment['end']} "
        f"-> output ep {segment['output_episode']} ({step_text})"
    )


COLUMNS_NOTE = (
    "This output has no `sbr_report.json` / `sbr_frames.npz` (LeRobot's `lerobot-edit-dataset` "
    "operations keep the dataset's columns only), so this view shows what the `sbr.*` columns hold: each "
    "output episode's frames, weight and retrieval step, and where it came from "
    "(`sbr.source_episode`, `sbr.source_frame`). Not shown: F per step and the δ line, the latent map, "
    "and the imperfect frames that were not retrieved. Inspect the unedited output for those."
)


def _columns_report_markdown(output: RetrievalOutput) -> str:
    table = output.table
    episodes = table.episodes()
    experts = sum(1 for _, e in episodes if table.is_expert[table.episode_rows(MAIN_SOURCE, e)].all())
    retrieved = table.step >= 0
    return "\n".join(
        [
            f"# Retrieval output `{output.root.name}` (from its columns)",
            "",
            COLUMNS_NOTE,
            "",
            f"- {len(episodes)} episodes: {experts} expert, {len(episodes) - experts} retrieved segments",
            f"- {len(table)} frames: {int(table.is_expert.sum())} expert, {int(retrieved.sum())} retrieved "
            f"(steps 0-{table.num_steps - 1}), {int((table.category == CONTEXT).sum())} context (weight 0)",
        ]
    )


def _columns_episode_markdown(output: RetrievalOutput, view: EpisodeView) -> str:
    table = output.table
    rows = view.rows
    src_ep = np.unique(table.source_episode[rows])
    src_frame = table.source_frame[rows]
    frames = f"source frames {int(src_frame.min())}-{int(src_frame.max())}"
    kind = "EXPERT" if view.is_expert else "retrieved segment"
    steps = table.step[rows]
    retrieved = steps >= 0
    text = (
        f"# {view.label}: {kind}\n\n{len(rows)} frames from source episode(s) "
        f"{', '.join(str(int(e)) for e in src_ep)}, {frames}."
    )
    if not view.is_expert:
        span = ""
        if retrieved.any():
            span = f" (steps {int(steps[retrieved].min())}-{int(steps[retrieved].max())})"
        text += f" {int(retrieved.sum())} retrieved{span}, {int((~retrieved).sum())} context (weight 0)."
    return text + "\n\nNo F values here: the output's sbr_frames.npz is gone (see the Retrieval tab)."


def report_markdown(output: RetrievalOutput, lmap: LatentMap | None) -> str:
    if output.from_columns or lmap is None:
        return _columns_report_markdown(output)
    r = output.report
    p = r["parameters"]
    crit, thr = criterion_names(r)
    search = r.get("search", {}).get(str(p.get("delta")), {})
    lines = [
        f"# Retrieval of `{r['source']['repo_id']}`",
        "",
        f"Output: `{output.root}`" + (f" (`{r['output']['repo_id']}`)" if r.get("output") else ""),
        "",
        f"- method `{p.get('method', 'sbr')}`, search `{p.get('search')}`, encoder `{p.get('encoder')}`",
        f"- {thr} = {output.table.threshold:g}, K = {p.get('k')}, γ = {p.get('gamma')}, context "
        f"{p.get('context_before')} before / {p.get('context_after')} after",
        f"- radius {search.get('radius', float('nan')):.4g}; retrieved per step "
        f"{search.get('retrieved_per_step')}; {search.get('num_retrieved')} frames in "
        f"{len(r.get('segments', []))} segments",
        f"- {len(r['expert_episodes'])} expert episodes ({r.get('num_expert_frames')} frames), "
        f"{len(r['imperfect_episodes'])} imperfect ({r.get('num_imperfect_frames')} frames)",
        *_sources_markdown(r),
        "",
        f"Latent map: {latent_name(r)}, {lmap.description}. Colours: expert green, retrieved by step "
        f"(purple = step 0 to yellow = step K-1), reached ({crit} > {thr}, not retrieved) light blue, "
        "rejected grey; the white dot is the current frame.",
    ]
    return "\n".join(lines)


def _sources_markdown(report: dict) -> list[str]:
    """One line per dataset the retrieval read beside the main one, with what was retrieved from it."""
    counts = report.get("retrieved_by_source") or {}
    lines = []
    for entry in source_entries(report)[1:]:
        c = counts.get(entry["name"])
        got = (
            f": {c['retrieved']} of {c['imperfect_frames']} frames retrieved, {c['segments']} segments"
            if c
            else ""
        )
        lines.append(f"- {entry['role']} dataset `{entry['name']}` = `{entry.get('repo_id')}`{got}")
    main = counts.get("main")
    if main and lines:
        lines.insert(0, f"- main dataset: {main['retrieved']} of {main['imperfect_frames']} frames retrieved")
    return lines


def episode_markdown(output: RetrievalOutput, view: EpisodeView, classes: np.ndarray) -> str:
    if output.from_columns:
        return _columns_episode_markdown(output, view)
    r = output.report
    table = output.table
    crit, thr = criterion_names(r)
    n = len(view.rows)
    if view.is_expert:
        out = expert_output_episode(r, view.source, view.episode)
        where = f" as output episode {out}" if out is not None else ""
        return (
            f"# {view.label}: EXPERT\n\n{n} frames, kept whole{where} with weight 1. Expert frames are the "
            f"reference set of the search, so they have no {crit}."
        )
    steps = table.step[view.rows]
    retrieved = steps >= 0
    lines = [
        f"# {view.label}: imperfect",
        "",
        f"{n} frames: {int(retrieved.sum())} retrieved"
        + (f" (steps {int(steps[retrieved].min())}-{int(steps[retrieved].max())})" if retrieved.any() else "")
        + f", {int(table.expert_like[view.rows].sum())} expert-like ({crit} > {thr} at step 0), "
        f"{int((classes == REACHED).sum())} reached and not retrieved, {int((classes == CONTEXT).sum())} "
        f"context, {int((classes == REJECTED).sum())} rejected.",
        "",
    ]
    segs = segments_of(r, view.episode, view.source)
    if segs:
        lines += [
            "| output episode | frames written | retrieved | steps |",
            "|---|---|---|---|",
        ]
        for s in segs:
            lines.append(
                f"| {s['output_episode']} | {s['start']}-{s['end']} | {s['first_retrieved']}-"
                f"{s['last_retrieved']} ({s['num_retrieved']}) | {s['steps']} |"
            )
    else:
        lines.append("No segment of this episode was retrieved.")
    return "\n".join(lines)
