"""Static PNG figures `lerobot-sbr retrieve` writes beside its report (matplotlib, no display needed).

- ``sbr_similarity.png``: F over time for a sample of imperfect episodes, the δ line and the retrieved
  frames shaded by retrieval step (the paper's "Demonstration of behavior retrieval by SBR").
- ``sbr_latent_map.png``: the latents of every frame in 2-D (PCA), coloured expert / retrieved (by step) /
  reached / rejected.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from lerobot_sbr.constants import LATENT_MAP_FIGURE, SIMILARITY_FIGURE
from lerobot_sbr.datasets.retrieval_output import MAIN_SOURCE, method_of, segments_of
from lerobot_sbr.inspection.latent_map import latent_map
from lerobot_sbr.inspection.output import (
    EXPERT,
    EXPERT_COLOR,
    REACHED,
    REACHED_COLOR,
    REJECTED,
    REJECTED_COLOR,
    RETRIEVED,
    THRESHOLD_COLOR,
    FrameTable,
    criterion_names,
    frame_table,
    latent_name,
    step_color,
)

logger = logging.getLogger(__name__)

DPI = 120


def _rgb(color: tuple[int, int, int], alpha: float | None = None) -> tuple[float, ...]:
    rgb = tuple(c / 255.0 for c in color)
    return rgb if alpha is None else (*rgb, alpha)


def sample_imperfect_episodes(table: FrameTable, report: Mapping, count: int = 6) -> list[int]:
    """Up to ``count`` imperfect source episodes to plot: about two thirds with retrieved frames and the
    rest without (so the figure shows what is rejected too), evenly spread over each group.

    Args:
        table: The frame table.
        report: The retrieval report.
        count: How many episodes at most.
    """
    imperfect = sorted(int(e) for e in report.get("imperfect_episodes", []))
    on_main = table.source == MAIN_SOURCE
    with_retrieval = {int(e) for e in np.unique(table.episode[on_main & (table.step >= 0)])}
    hits = [e for e in imperfect if e in with_retrieval]
    misses = [e for e in imperfect if e not in with_retrieval]

    def spread(items: list[int], k: int) -> list[int]:
        if k >= len(items):
            return list(items)
        return [items[int(i)] for i in np.linspace(0, len(items) - 1, k).round().astype(int)]

    n_hits = min(len(hits), max(count - len(misses), int(np.ceil(count * 2 / 3))))
    chosen = spread(hits, n_hits) + spread(misses, count - n_hits)
    return sorted(chosen)[:count]


def _similarity_panel(ax, table: FrameTable, report: Mapping, episode: int, main_label: str) -> set[int]:
    """One episode's panel of :func:`similarity_figure`; returns the retrieval steps it shows."""
    crit, thr = criterion_names(report)
    num_steps = table.num_steps
    used_steps: set[int] = set()
    idx = table.episode_rows(MAIN_SOURCE, episode)
    frames = table.frame[idx]
    crit0 = table.criterion[0, idx]
    steps = table.step[idx]
    segs = segments_of(report, episode)
    for seg in segs:
        ax.axvspan(int(seg["start"]) - 0.5, int(seg["end"]) + 0.5, color="0.9", lw=0)
    for f, s in zip(frames, steps, strict=True):
        if s >= 0:
            ax.axvspan(f - 0.5, f + 0.5, color=_rgb(step_color(int(s), num_steps), 0.45), lw=0)
            used_steps.add(int(s))
    ax.plot(frames, crit0, color="black", lw=1.4, label=main_label)
    if len(table.criterion) > 1:
        ax.plot(
            frames,
            table.criterion[-1, idx],
            color="0.45",
            lw=1.0,
            ls="--",
            label=f"{crit} at the last step ({len(table.criterion) - 1})",
        )
    ax.axhline(
        table.threshold, color=_rgb(THRESHOLD_COLOR), lw=1.2, ls=":", label=f"{thr} = {table.threshold:g}"
    )
    like = table.expert_like[idx]
    if like.any():  # a strip along the bottom edge (x in data, y in axes coordinates)
        ax.plot(
            frames[like],
            np.full(like.sum(), 0.03),
            "s",
            color=_rgb(EXPERT_COLOR),
            ms=3,
            transform=ax.get_xaxis_transform(),
        )
    out = ", ".join(str(s["output_episode"]) for s in segs)
    ax.set_title(
        f"episode {episode}: {int((steps >= 0).sum())}/{len(idx)} frames retrieved, "
        f"{len(segs)} segment(s)" + (f" -> output episode(s) {out}" if out else ""),
        fontsize=9,
        loc="left",
    )
    ax.set_ylabel(crit)
    ax.set_xlim(frames.min() - 0.5, frames.max() + 0.5)
    ax.tick_params(labelsize=8)
    return used_steps


def similarity_figure(table: FrameTable, report: Mapping, path: Path, episodes: list[int]) -> Path:
    """F (or the baseline's criterion) over time for ``episodes``, the threshold line, and the retrieved
    frames shaded by retrieval step; expert-like frames (above the threshold at step 0) marked below."""
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    crit, thr = criterion_names(report)
    params = report.get("parameters", {})
    is_ilid = method_of(report) == "ilid"
    main_label = f"{crit} (discriminator)" if is_ilid else f"{crit} vs the expert set (step 0)"
    num_steps = table.num_steps
    rows = max(1, len(episodes))
    fig = Figure(figsize=(9.0, 1.0 + 1.9 * rows), dpi=DPI, layout="constrained")
    axes = fig.subplots(rows, 1, squeeze=False)[:, 0]
    used_steps: set[int] = set()
    for ax, episode in zip(axes, episodes, strict=False):
        used_steps |= _similarity_panel(ax, table, report, episode, main_label)
    if not episodes:
        axes[0].text(0.5, 0.5, "no imperfect episode", ha="center", va="center", transform=axes[0].transAxes)
    axes[-1].set_xlabel("frame index")
    handles, labels = axes[0].get_legend_handles_labels()
    for s in sorted(used_steps):
        handles.append(Patch(color=_rgb(step_color(s, num_steps), 0.45)))
        labels.append(f"retrieved at step {s}")
    if report.get("segments"):
        handles.append(Patch(color="0.9"))
        labels.append("segment written (with context)")
    if table.expert_like.any():
        handles.append(Patch(color=_rgb(EXPERT_COLOR)))
        labels.append(f"expert-like ({crit} > {thr} at step 0)")
    fig.legend(
        handles, labels, loc="outside lower center", ncols=min(4, len(labels)), fontsize=8, frameon=False
    )
    search = "" if is_ilid else f", search {params.get('search')}"
    fig.suptitle(
        f"{_method_title(report)}: {crit} over time, {thr} = {table.threshold:g}, "
        f"K = {params.get('k')}{search}",
        fontsize=10,
    )
    fig.savefig(path)
    return path


def _method_title(report: Mapping) -> str:
    if method_of(report) == "ilid":
        return f"ILID baseline on {report['source']['repo_id']}"
    return f"SBR on {report['source']['repo_id']}"


def latent_map_figure(
    table: FrameTable, report: Mapping, coords: np.ndarray, description: str, path: Path
) -> Path:
    """Every frame's latent in 2-D, coloured by class (rejected drawn first, expert last)."""
    from matplotlib.figure import Figure

    num_steps = table.num_steps
    fig = Figure(figsize=(7.5, 6.5), dpi=DPI, layout="constrained")
    ax = fig.subplots()
    size = float(np.clip(4000.0 / max(len(table), 1), 1.0, 14.0))
    groups = [
        (REJECTED, "rejected", _rgb(REJECTED_COLOR)),
        (REACHED, "reached (not retrieved)", _rgb(REACHED_COLOR)),
    ]
    for class_id, label, color in groups:
        mask = table.category == class_id
        if mask.any():
            ax.scatter(
                *coords[mask].T, s=size, color=color, lw=0, label=f"{label} ({mask.sum()})", rasterized=True
            )
    retrieved = table.category >= RETRIEVED
    for s in np.unique(table.category[retrieved] - RETRIEVED):
        mask = table.category == RETRIEVED + s
        ax.scatter(
            *coords[mask].T,
            s=size * 1.5,
            color=_rgb(step_color(int(s), num_steps)),
            lw=0,
            label=f"retrieved at step {s} ({mask.sum()})",
            rasterized=True,
        )
    mask = table.category == EXPERT
    if mask.any():
        ax.scatter(
            *coords[mask].T,
            s=size * 1.5,
            color=_rgb(EXPERT_COLOR),
            lw=0,
            label=f"expert ({mask.sum()})",
            rasterized=True,
        )
    ax.set_xlabel("component 1")
    ax.set_ylabel("component 2")
    ax.legend(fontsize=8, markerscale=2.0, loc="best", framealpha=0.8)
    ax.set_title(f"{_method_title(report)}: {latent_name(report)} ({description})", fontsize=10)
    fig.savefig(path)
    return path


def write_report_figures(
    folder: str | Path, report: Mapping, arrays: Mapping[str, np.ndarray], max_episodes: int = 6
) -> list[Path]:
    """Writes ``sbr_similarity.png`` and ``sbr_latent_map.png`` into ``folder``.

    Call it with the report and the arrays `retrieve` writes to ``sbr_frames.npz`` (a dict, or the loaded
    ``NpzFile``). Figures are a by-product: when matplotlib is missing, this logs a warning and writes
    nothing rather than failing the retrieval.

    Args:
        folder: Where to write (the output dataset's folder, or its staging folder).
        report: The retrieval report (``sbr_report.json``).
        arrays: ``latents``, ``source``, ``episode_index``, ``frame_index``, ``is_expert``,
            ``imperfect_rows``, ``f_values``, ``step``, ``weight``, ``expert_like``, ``delta``.
        max_episodes: Imperfect episodes in the similarity figure.

    Returns:
        The files written.
    """
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        logger.warning(
            "matplotlib is not installed, so the report figures (%s, %s) were not written; "
            "`pip install matplotlib` to get them.",
            SIMILARITY_FIGURE,
            LATENT_MAP_FIGURE,
        )
        return []
    folder = Path(folder)
    table = frame_table(arrays, report)
    episodes = sample_imperfect_episodes(table, report, max_episodes)
    written = [similarity_figure(table, report, folder / SIMILARITY_FIGURE, episodes)]
    lmap = latent_map(arrays["latents"], "pca")
    written.append(
        latent_map_figure(table, report, lmap.coords, lmap.description, folder / LATENT_MAP_FIGURE)
    )
    logger.info("Wrote %s", ", ".join(str(p) for p in written))
    return written
