"""`lerobot-sbr retrieve`: from a LeRobotDataset to a new LeRobotDataset of expert + retrieved episodes."""

from __future__ import annotations

import json
import logging
import platform
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from lerobot_sbr import __version__
from lerobot_sbr.constants import ARRAYS_NAME, EXPERT_STEP, REPORT_NAME
from lerobot_sbr.datasets.camera_features import ImageFeatureOptions, camera_arrays
from lerobot_sbr.datasets.reading import (
    check_same_features,
    load_lerobot_dataset,
    read_source,
    select_expert_episodes,
)
from lerobot_sbr.datasets.writing import OutputEpisode, atomic_output, write_dataset
from lerobot_sbr.engine.ilid import IlidConfig, ilid_select
from lerobot_sbr.engine.search import SearchConfig, SearchResult, backward_search
from lerobot_sbr.engine.segments import Segment, group_segments, segment_frame_labels
from lerobot_sbr.engine.standardize import BlockStandardizer, standardize_actions
from lerobot_sbr.engine.world_model_training import WorldModelConfig, embed
from lerobot_sbr.errors import SBRError
from lerobot_sbr.inspection.figures import write_report_figures

logger = logging.getLogger(__name__)


@dataclass
class RetrieveOptions:
    """Everything `lerobot-sbr retrieve` takes (see ``lerobot-sbr retrieve --help``)."""

    repo_id: str
    root: str | None = None
    revision: str | None = None
    expert_episodes: str | None = None
    expert_task: str | None = None
    expert_repo_id: str | None = None
    expert_root: str | None = None
    expert_success_key: str | None = None
    deltas: list[float] = field(default_factory=lambda: [0.95])
    k: int = 10
    gamma: float = 0.9
    search: str = "trace"
    method: str = "sbr"
    ilid_threshold: float = 0.5
    encoder: str = "world_model"
    world_model: WorldModelConfig = field(default_factory=WorldModelConfig)
    image: ImageFeatureOptions = field(default_factory=ImageFeatureOptions)
    context_before: int = 0
    context_after: int = 9
    device: str = "cpu"
    output_repo_id: str | None = None
    output_root: str | None = None
    force: bool = False
    dry_run: bool = False
    push_to_hub: bool = False
    private: bool = False
    progress: bool = True


@dataclass
class RetrieveOutcome:
    """What a run produced: the search results per δ and, unless a dry run, where the dataset went."""

    results: dict[float, SearchResult]
    segments: list[Segment]
    output_root: Path | None
    output_repo_id: str
    report: dict
    num_expert_episodes: int
    num_expert_frames: int
    num_imperfect_frames: int
    imperfect_episode: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    imperfect_frame: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))


def _overlaps(a: Path, b: Path) -> bool:
    return a == b or a in b.parents or b in a.parents


def resolve_output(opts: RetrieveOptions) -> tuple[str, Path]:
    """The output repo id and folder: ``<repo-id>_sbr`` and ``<root>_sbr`` (or the LeRobot cache).

    The output may not be, contain or lie inside the source or the expert dataset's folder: replacing it
    (with ``--force``) would delete data that retrieval only reads.
    """
    from lerobot.utils.constants import HF_LEROBOT_HOME

    repo_id = opts.output_repo_id or f"{opts.repo_id}_sbr"
    input_root = (Path(opts.root) if opts.root else Path(HF_LEROBOT_HOME) / opts.repo_id).resolve()
    if opts.output_root:
        root = Path(opts.output_root).resolve()
    elif opts.root:
        root = input_root.with_name(input_root.name + "_sbr")
    else:
        root = (Path(HF_LEROBOT_HOME) / repo_id).resolve()
    protected = {"source dataset (--root)": input_root}
    if opts.expert_repo_id:
        expert_root = (
            Path(opts.expert_root) if opts.expert_root else Path(HF_LEROBOT_HOME) / opts.expert_repo_id
        )
        protected["expert dataset (--expert-root)"] = expert_root.resolve()
    for name, folder in protected.items():
        if _overlaps(root, folder):
            raise SBRError(
                f"The output folder {root} would overwrite the input: it is, holds or lies inside the {name} "
                f"at {folder}, which retrieval never modifies. Choose an --output-root outside it."
            )
    if repo_id == opts.repo_id:
        raise SBRError(f"The output repo id equals the input's ({repo_id}); choose another --output-repo-id.")
    return repo_id, root


def validate_options(opts: RetrieveOptions) -> None:
    """Checks every parameter before any data is read."""
    if not opts.deltas:
        raise SBRError("Give at least one --delta.")
    if opts.method not in ("sbr", "ilid"):
        raise SBRError(f"Unknown --method {opts.method!r}; choose sbr or ilid.")
    if len(opts.deltas) > 1 and not opts.dry_run:
        raise SBRError(
            f"Several --delta values ({opts.deltas}) are only allowed with --dry-run; pick one to write."
        )
    for delta in opts.deltas:
        SearchConfig(delta=delta, k=opts.k, gamma=opts.gamma, mode=opts.search).validate()
    opts.world_model.validate()
    if opts.context_before < 0 or opts.context_after < 0:
        raise SBRError("--context-before and --context-after must be >= 0.")
    if opts.expert_root and not opts.expert_repo_id:
        raise SBRError("--expert-root needs --expert-repo-id (the expert dataset's repo id).")
    rules = [opts.expert_episodes, opts.expert_task, opts.expert_repo_id, opts.expert_success_key]
    if sum(r is not None for r in rules) != 1:
        raise SBRError(
            "Choose the expert episodes with exactly one of --expert-episodes, --expert-task, "
            "--expert-repo-id or --expert-success-key."
        )


def run_retrieve(opts: RetrieveOptions) -> RetrieveOutcome:
    """Runs the whole pipeline: load, embed, search, and (unless a dry run) write the output dataset."""
    t_start = time.perf_counter()
    validate_options(opts)
    output_repo_id, output_root = (None, None)
    if not opts.dry_run:
        output_repo_id, output_root = resolve_output(opts)
        if output_root.exists() and not opts.force:
            raise SBRError(
                f"Output folder {output_root} already exists; pass --force to replace it, or choose "
                "another --output-root."
            )
    timings: dict[str, float] = {}

    t = time.perf_counter()
    main_ds = load_lerobot_dataset(opts.repo_id, opts.root, opts.revision)
    main = read_source(main_ds)
    if opts.expert_repo_id:
        expert_ds = load_lerobot_dataset(opts.expert_repo_id, opts.expert_root, flag="--expert-root")
        check_same_features(main_ds, expert_ds)
        expert = read_source(expert_ds)
        expert_eps = expert.episodes
        imperfect_eps = main.episodes
    else:
        expert = main
        expert_eps = select_expert_episodes(
            main, opts.expert_episodes, opts.expert_task, opts.expert_success_key
        )
        imperfect_eps = [ep for ep in main.episodes if ep not in set(expert_eps)]
    image_kind, main_cams = camera_arrays(main, opts.image)
    expert_cams = main_cams if expert is main else camera_arrays(expert, opts.image)[1]
    main_images = expert_images = None
    if image_kind == "scratch":
        main_images = np.stack(list(main_cams.values()), axis=1)
        expert_images = np.stack(list(expert_cams.values()), axis=1)
    else:
        for src, cams in (
            ((main, main_cams), (expert, expert_cams)) if expert is not main else ((main, main_cams),)
        ):
            src.blocks.extend(cams.items())
    if not imperfect_eps:
        raise SBRError(
            f"All {len(expert_eps)} episodes are expert, so there is no imperfect data to retrieve "
            "from. Select fewer expert episodes or add imperfect ones."
        )
    timings["load"] = time.perf_counter() - t

    expert_rows = np.flatnonzero(np.isin(expert.episode_index, expert_eps))
    imperfect_rows = np.flatnonzero(np.isin(main.episode_index, imperfect_eps))
    if expert is main:
        all_states, all_actions, all_episodes = main.states, main.actions, main.episode_index
        all_images = main_images
        expert_slice = expert_rows
        imperfect_slice = imperfect_rows
    else:
        offset = max(main.episodes) + 1
        all_states = np.concatenate([main.states, expert.states])
        all_actions = np.concatenate([main.actions, expert.actions])
        all_episodes = np.concatenate([main.episode_index, expert.episode_index + offset])
        all_images = None if main_images is None else np.concatenate([main_images, expert_images])
        expert_slice = expert_rows + len(main.episode_index)
        imperfect_slice = imperfect_rows

    t = time.perf_counter()
    standardizer = BlockStandardizer.fit(all_states, main.block_dims, [name for name, _ in main.blocks])
    states = standardizer.transform(all_states)
    actions = standardize_actions(all_actions)
    results: dict[float, SearchResult] = {}
    if opts.method == "ilid":
        if all_images is not None:
            raise SBRError(
                "--method ilid classifies state vectors; use --image-features r3m18/resnet18/none."
            )
        latents, train_log = states, None
        timings["embed"] = time.perf_counter() - t
        for delta in opts.deltas:  # δ plays no part in ILID; the threshold is --ilid-threshold
            config = IlidConfig(
                k=opts.k, gamma=opts.gamma, threshold=opts.ilid_threshold, seed=opts.world_model.seed
            )
            results[delta] = ilid_select(
                states[expert_slice],
                states[imperfect_slice],
                main.episode_index[imperfect_rows],
                config,
                opts.progress,
            )
    else:
        latents, _, train_log = embed(
            states,
            actions,
            all_episodes,
            opts.encoder,
            opts.world_model,
            opts.device,
            opts.progress,
            all_images,
        )
        timings["embed"] = time.perf_counter() - t
        for delta in opts.deltas:
            config = SearchConfig(
                delta=delta, k=opts.k, gamma=opts.gamma, mode=opts.search, device=opts.device
            )
            results[delta] = backward_search(
                latents[expert_slice], latents[imperfect_slice], main.episode_index[imperfect_rows], config
            )
    timings["search"] = sum(sum(r.seconds.values()) for r in results.values())

    report = {
        "lerobot_sbr_version": __version__,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "source": {
            "repo_id": opts.repo_id,
            "root": str(Path(main_ds.root).resolve()),
            "revision": opts.revision,
            "num_episodes": len(main.episodes),
            "num_frames": int(len(main.episode_index)),
        },
        "expert_source": (
            {"repo_id": opts.expert_repo_id, "root": str(Path(expert.dataset.root).resolve())}
            if expert is not main
            else None
        ),
        "expert_selection": {
            k: getattr(opts, k)
            for k in ("expert_episodes", "expert_task", "expert_repo_id", "expert_success_key")
        },
        "expert_episodes": [int(e) for e in expert_eps],
        "imperfect_episodes": [int(e) for e in imperfect_eps],
        "num_expert_frames": int(len(expert_rows)),
        "num_imperfect_frames": int(len(imperfect_rows)),
        "state_blocks": dict(zip(standardizer.block_names, standardizer.block_dims, strict=True)),
        "image_features": {
            "kind": image_kind,
            "cameras": list(main_cams),
            "scratch_frames": None if main_images is None else list(main_images.shape[1:]),
            "cache": {k: round(v, 3) if isinstance(v, float) else v for k, v in opts.image.stats.items()},
        },
        "parameters": {
            "delta": opts.deltas[0] if len(opts.deltas) == 1 else opts.deltas,
            "k": opts.k,
            "gamma": opts.gamma,
            "search": opts.search,
            "method": opts.method,
            "encoder": opts.encoder if opts.method == "sbr" else None,
            "ilid_threshold": opts.ilid_threshold if opts.method == "ilid" else None,
            "world_model": asdict(opts.world_model),
            "context_before": opts.context_before,
            "context_after": opts.context_after,
            "device": opts.device,
        },
        "world_model_training": train_log.to_dict() if train_log else None,
        "search": {str(d): _search_summary(r) for d, r in results.items()},
        "versions": _versions(),
    }
    if opts.dry_run:
        report["timings_s"] = {k: round(v, 3) for k, v in timings.items()}
        return RetrieveOutcome(
            results,
            [],
            None,
            opts.output_repo_id or f"{opts.repo_id}_sbr",
            report,
            len(expert_eps),
            len(expert_rows),
            len(imperfect_rows),
            main.episode_index[imperfect_rows],
            main.frame_index[imperfect_rows],
        )

    result = results[opts.deltas[0]]
    if result.num_retrieved == 0 and opts.method == "ilid":
        raise SBRError(
            f"--method ilid selects nothing: {int(result.expert_like.sum())} imperfect frame(s) score above "
            f"--ilid-threshold {opts.ilid_threshold} (highest score {result.d_max:.3g}). Lower the threshold."
        )
    if result.num_retrieved == 0:
        raise SBRError(
            f"δ={opts.deltas[0]} retrieves nothing: {int(result.expert_like.sum())} imperfect frame(s) are "
            f"within the radius {result.radius:.4g} of the expert states, and none of them has a predecessor "
            "that is not itself that close. Lower --delta, or compare values first with "
            "`lerobot-sbr retrieve ... --dry-run --delta 0.9 0.95 0.98`; if every imperfect episode starts "
            "expert-like, there is nothing before them to retrieve."
        )
    imperfect_episode = main.episode_index[imperfect_rows]
    imperfect_frame = main.frame_index[imperfect_rows]
    segments = group_segments(
        result.step,
        main.episode_lengths,
        imperfect_episode,
        imperfect_frame,
        opts.context_before,
        opts.context_after,
    )
    out_episodes = [
        OutputEpisode(
            expert,
            "main" if expert is main else "expert",
            ep,
            0,
            expert.episode_lengths[ep] - 1,
            np.full(expert.episode_lengths[ep], EXPERT_STEP, np.int64),
            np.ones(expert.episode_lengths[ep], np.float32),
            "expert",
        )
        for ep in expert_eps
    ]
    retrieved_rows = np.flatnonzero(result.retrieved)
    step_by_frame: dict[int, dict[int, int]] = {}
    for row in retrieved_rows:
        step_by_frame.setdefault(int(imperfect_episode[row]), {})[int(imperfect_frame[row])] = int(
            result.step[row]
        )
    for seg in segments:
        _, steps, weights = segment_frame_labels(seg, step_by_frame[seg.source_episode], opts.gamma)
        out_episodes.append(
            OutputEpisode(main, "main", seg.source_episode, seg.start, seg.end, steps, weights, "retrieved")
        )

    report["segments"] = [
        {"output_episode": len(expert_eps) + i, **seg.to_dict()} for i, seg in enumerate(segments)
    ]
    report["expert_output_episodes"] = [
        {
            "output_episode": i,
            "source": e.source_name,
            "source_episode": int(e.source_episode),
            "length": e.length,
        }
        for i, e in enumerate(out_episodes[: len(expert_eps)])
    ]
    report["per_source_episode"] = _per_episode_counts(result, imperfect_episode, segments)
    report["output"] = {
        "repo_id": output_repo_id,
        "root": str(output_root),
        "num_episodes": len(out_episodes),
        "num_frames": int(sum(e.length for e in out_episodes)),
    }

    t = time.perf_counter()
    with atomic_output(output_root, opts.force) as stage:
        dataset_out = write_dataset(
            output_repo_id, stage, out_episodes, expert if expert is not main else main, opts.progress
        )
        timings["write"] = time.perf_counter() - t
        timings["total"] = time.perf_counter() - t_start
        report["timings_s"] = {k: round(v, 3) for k, v in timings.items()}
        (stage / REPORT_NAME).write_text(json.dumps(report, indent=2))
        # Everything `lerobot-sbr inspect` shows, so it recomputes nothing and loads no model. Rows are the
        # source dataset's frames, then (with --expert-repo-id) the expert dataset's.
        arrays = dict(
            latents=latents.astype(np.float32),
            source=np.concatenate(
                [np.zeros(len(main.episode_index), np.int8)]
                + ([] if expert is main else [np.ones(len(expert.episode_index), np.int8)])
            ),
            episode_index=np.concatenate(
                [main.episode_index] + ([] if expert is main else [expert.episode_index])
            ),
            frame_index=np.concatenate([main.frame_index] + ([] if expert is main else [expert.frame_index])),
            is_expert=np.isin(np.arange(len(latents)), expert_slice),
            imperfect_rows=imperfect_slice,
            f_values=result.f_values,
            step=result.step,
            weight=result.weight,
            expert_like=result.expert_like,
            radius=np.float64(result.radius),
            delta=np.float64(opts.deltas[0]),
        )
        np.savez_compressed(stage / ARRAYS_NAME, **arrays)
        write_report_figures(stage, report, arrays)
        _write_card(stage, dataset_out, report)
    if opts.push_to_hub:
        _push(output_repo_id, output_root, report)
    return RetrieveOutcome(
        results,
        segments,
        output_root,
        output_repo_id,
        report,
        len(expert_eps),
        len(expert_rows),
        len(imperfect_rows),
        imperfect_episode,
        imperfect_frame,
    )


def _search_summary(result: SearchResult) -> dict:
    return {
        "radius": result.radius,
        "d_min": result.d_min,
        "d_max": result.d_max,
        "retrieved_per_step": result.counts,
        "reached_per_step": result.reached_counts,
        "num_retrieved": result.num_retrieved,
        "num_expert_like": int(result.expert_like.sum()),
        "seconds": {k: round(v, 4) for k, v in result.seconds.items()},
    }


def _per_episode_counts(result: SearchResult, episode: np.ndarray, segments: list[Segment]) -> dict:
    out: dict[str, dict] = {}
    for ep in np.unique(episode):
        mask = episode == ep
        steps = result.step[mask]
        out[str(int(ep))] = {
            "frames": int(mask.sum()),
            "retrieved": int((steps >= 0).sum()),
            "expert_like": int(result.expert_like[mask].sum()),
            "segments": sum(1 for s in segments if s.source_episode == ep),
        }
    return out


def _versions() -> dict:
    import lerobot
    import torch

    return {
        "lerobot_sbr": __version__,
        "lerobot": getattr(lerobot, "__version__", "unknown"),
        "torch": torch.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


def card_description(report: dict) -> str:
    """Markdown text that says how the dataset was made."""
    p = report["parameters"]
    s = report["search"][str(p["delta"])]
    n_exp, n_imp = len(report["expert_episodes"]), len(report["imperfect_episodes"])
    out_repo = report.get("output", {}).get("repo_id")
    return (
        "This dataset was made by lerobot-sbr's state-based behavior retrieval (SBR) from "
        f"`{report['source']['repo_id']}`: its {n_exp} expert episodes, kept whole, plus "
        f"{len(report.get('segments', []))} segments retrieved from {n_imp} imperfect "
        "episodes by a backward search through a learned world-model latent space.\n\n"
        f"- Encoder: `{p['encoder']}`; search `{p['search']}` with δ={p['delta']}, K={p['k']}, "
        f"γ={p['gamma']} (latent radius {s['radius']:.4g}); retrieved frames per step: "
        f"{s['retrieved_per_step']}.\n"
        f"- Context padding: {p['context_before']} frame(s) before, {p['context_after']} after, weight 0.\n"
        "- Per-frame columns: `sbr.weight` (1 expert, γ^k retrieved at step k, 0 context), `sbr.step` "
        "(-1 expert, -2 context, k retrieved), `sbr.source_episode`, `sbr.source_frame`.\n"
        f"- Full parameters, counts and segments: `{REPORT_NAME}`.\n\n"
        f"Train on it with `lerobot-train --dataset.repo_id={out_repo} --policy.type=baku_sbr` "
        "(the `baku_sbr` policy reads `sbr.weight`)."
    )


def _write_card(root: Path, dataset, report: dict) -> None:
    from lerobot.datasets import create_lerobot_dataset_card

    card = create_lerobot_dataset_card(
        tags=["lerobot-sbr", "sbr", "behavior-retrieval"],
        dataset_info=dataset.meta.info,
        license="apache-2.0",
        repo_id=report["output"]["repo_id"],
        dataset_description=card_description(report),
    )
    card.save(root / "README.md")


def _push(repo_id: str, root: Path, report: dict) -> None:
    from lerobot.datasets import LeRobotDataset

    dataset = LeRobotDataset(repo_id, root=root)
    dataset.push_to_hub(tags=["lerobot-sbr", "sbr"], dataset_description=card_description(report))


def summary_lines(outcome: RetrieveOutcome) -> list[str]:
    """A human-readable summary of a run (dry run: per δ)."""
    lines = [
        f"Expert: {outcome.num_expert_episodes} episodes, {outcome.num_expert_frames} frames; imperfect: "
        f"{outcome.num_imperfect_frames} frames."
    ]
    lines.append(f"{'delta':>7} {'radius':>10} {'expert-like':>11} {'total':>7}  retrieved per step")
    for delta, r in outcome.results.items():
        lines.append(
            f"{delta:>7} {r.radius:>10.4g} {int(r.expert_like.sum()):>11d} {r.num_retrieved:>7d}  {r.counts}"
        )
    if outcome.output_root is not None:
        out = outcome.report["output"]
        lines.append(
            f"Segments: {len(outcome.segments)} from "
            f"{len({s.source_episode for s in outcome.segments})} imperfect episodes."
        )
        lines.append(
            f"Wrote {out['num_episodes']} episodes ({out['num_frames']} frames) to {outcome.output_root} "
            f"as {outcome.output_repo_id}; report: {outcome.output_root / REPORT_NAME}"
        )
        lines.append(
            f"Next: lerobot-train --dataset.repo_id={outcome.output_repo_id} "
            f"--dataset.root={outcome.output_root} --policy.type=act --policy.push_to_hub=false"
        )
    return lines
