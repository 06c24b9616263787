"""`lerobot-sbr retrieve`: from a LeRobotDataset to a new LeRobotDataset of expert + retrieved episodes.

:func:`run_retrieve` runs named steps, each a few calls into :mod:`lerobot_sbr.datasets` and
:mod:`lerobot_sbr.engine`: :func:`handle_load` (one :class:`Pool` of the source dataset's frames and, with
``--expert-repo-id``, the expert dataset's), :func:`handle_embed`, :func:`handle_search`,
:func:`handle_report`, :func:`handle_output_episodes` and :func:`handle_write`.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import NamedTuple

import numpy as np

from lerobot_sbr import __version__
from lerobot_sbr.constants import EXPERT_STEP, REPORT_NAME, WEIGHTED_POLICIES
from lerobot_sbr.datasets.camera_features import ImageFeatureOptions, camera_features
from lerobot_sbr.datasets.dataset_card import push_card, push_to_hub_kwargs, write_card
from lerobot_sbr.datasets.reading import (
    SourceData,
    load_lerobot_dataset,
    read_source,
    select_expert_episodes,
)
from lerobot_sbr.datasets.retrieval_output import (
    EXPERT_ROLE,
    EXPERT_SOURCE,
    MAIN_ROLE,
    MAIN_SOURCE,
    PRIOR_ROLE,
    RetrievalArrays,
    RetrievalReport,
    prior_name,
)
from lerobot_sbr.datasets.source_matching import check_same_features, output_key_map, parse_name_map
from lerobot_sbr.datasets.staging import check_output_location, recover_leftovers, staged_output
from lerobot_sbr.datasets.writing import OutputEpisode, write_dataset
from lerobot_sbr.engine.action_agreement import action_agreement
from lerobot_sbr.engine.delta_selection import (
    AutoDeltaConfig,
    DeltaChoice,
    choose_by_expert_spread,
    choose_by_holdout,
)
from lerobot_sbr.engine.ilid import ilid_select
from lerobot_sbr.engine.search import SearchResult, backward_search
from lerobot_sbr.engine.segments import Segment, group_segments, retrieved_runs, segment_frame_labels
from lerobot_sbr.engine.standardize import BlockStandardizer, standardize_actions
from lerobot_sbr.engine.world_model_training import TrainingLog, config_dict, embed
from lerobot_sbr.errors import SBRError
from lerobot_sbr.inspection.figures import write_report_figures
from lerobot_sbr.retrieve.config import AUTO_DELTA, RetrieveOptions
from lerobot_sbr.retrieve.distributed import embed_shards, launched_group
from lerobot_sbr.retrieve.output_order import order_output_episodes, output_episode_numbers
from lerobot_sbr.versions import package_versions

logger = logging.getLogger(__name__)


@dataclass
class RetrieveOutcome:
    """What a run produced: the search results per δ and, unless a dry run, where the dataset went."""

    results: dict[float, SearchResult]
    segments: list[Segment]
    output_root: Path | None
    output_repo_id: str
    report: RetrievalReport
    num_expert_episodes: int
    num_expert_frames: int
    num_imperfect_frames: int
    imperfect_episode: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    imperfect_frame: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    push_error: str | None = None


@dataclass
class Pool:
    """Every frame of the run as one table: the source dataset's rows, then (with ``--expert-repo-id``)
    the expert dataset's, then each prior's (``--prior-repo-id``).

    Attributes:
        sources: The datasets read, indexed by the ``source`` column (``MAIN_SOURCE``, ``EXPERT_SOURCE``,
            then the priors).
        expert_source: The source of the expert episodes: ``EXPERT_SOURCE`` for a separate expert dataset,
            else ``MAIN_SOURCE``.
        expert_episodes: Expert episode indices, in the expert source.
        imperfect_episodes: Imperfect episode indices, in the main source (every prior episode is imperfect
            too).
        source: Source of each row, (N,) int8.
        episode_index: Episode of each row in its dataset, (N,).
        frame_index: Frame of each row in its episode, (N,).
        states: State blocks of each row, camera features included, (N, D) float64.
        actions: Action of each row, (N, A).
        images: Scratch camera frames of each row, (N, cameras, 3, s, s) uint8, or None.
        image_kind: The camera features used (``none`` when no camera is).
        cameras: Camera keys used.
        camera_stats: Feature-cache hits and misses and decode/encode seconds, summed over the sources.
        priors: The sources that are priors.
        prior_episodes: The episodes of each prior that ``--prior-tasks`` keeps (the pool holds only their
            rows; every one is imperfect).
    """

    sources: list[SourceData]
    expert_source: int
    expert_episodes: list[int]
    imperfect_episodes: list[int]
    source: np.ndarray
    episode_index: np.ndarray
    frame_index: np.ndarray
    states: np.ndarray
    actions: np.ndarray
    images: np.ndarray | None
    image_kind: str
    cameras: list[str]
    camera_stats: dict
    priors: list[int] = field(default_factory=list)
    prior_episodes: dict[int, list[int]] = field(default_factory=dict)

    @property
    def main(self) -> SourceData:
        """The source dataset (``--repo-id``)."""
        return self.sources[MAIN_SOURCE]

    @property
    def experts(self) -> SourceData:
        """The dataset the expert episodes come from."""
        return self.sources[self.expert_source]

    @cached_property
    def is_expert(self) -> np.ndarray:
        """Rows of the expert episodes, (N,) bool."""
        return (self.source == self.expert_source) & np.isin(self.episode_index, self.expert_episodes)

    @cached_property
    def expert_rows(self) -> np.ndarray:
        """Indices of the expert rows."""
        return np.flatnonzero(self.is_expert)

    @cached_property
    def imperfect_rows(self) -> np.ndarray:
        """Indices of the rows of the imperfect episodes: the main source's and every prior's."""
        main = (self.source == MAIN_SOURCE) & np.isin(self.episode_index, self.imperfect_episodes)
        return np.flatnonzero(main | np.isin(self.source, self.priors))  # the pool holds kept priors only

    @property
    def source_names(self) -> list[str]:
        """The name of each source: ``main``, ``expert`` (a separate expert dataset), ``p1``, ``p2``..."""
        first_prior = len(self.sources) - len(self.priors)
        return [
            MAIN_ROLE
            if i == MAIN_SOURCE
            else EXPERT_ROLE
            if i < first_prior
            else prior_name(i - first_prior + 1)
            for i in range(len(self.sources))
        ]

    def source_role(self, index: int) -> str:
        """``main``, ``expert`` or ``prior``."""
        return PRIOR_ROLE if index in self.priors else self.source_names[index]

    @cached_property
    def standardized(self) -> tuple[np.ndarray, np.ndarray]:
        """The states (per block) and actions of every row, standardised (the world model, ``--delta auto``
        and ``--action-agreement`` read the same arrays)."""
        names = [name for name, _ in self.main.blocks]
        states = BlockStandardizer.fit(self.states, self.main.block_dims, names).transform(self.states)
        return states, standardize_actions(self.actions)

    @cached_property
    def _episode_offset(self) -> int:
        return max(max(s.episodes) for s in self.sources) + 1

    @cached_property
    def training_episodes(self) -> np.ndarray:
        """Episode of each row, numbered apart per source (the world model's windows and the search's
        predecessors stay inside one episode of one dataset)."""
        return self.episode_index + self.source.astype(np.int64) * self._episode_offset

    def split_episode(self, numbered: int) -> tuple[int, int]:
        """The ``(source, episode)`` of an episode number of :attr:`training_episodes`."""
        return divmod(int(numbered), self._episode_offset)

    def numbered_lengths(self) -> dict[int, int]:
        """Frames of every episode, by its :attr:`training_episodes` number."""
        return {
            i * self._episode_offset + ep: n
            for i, s in enumerate(self.sources)
            for ep, n in s.episode_lengths.items()
        }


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
    for i, prior in enumerate(opts.prior_repo_id or []):
        folder = Path(opts.prior_root[i]) if opts.prior_root else Path(HF_LEROBOT_HOME) / prior
        protected[f"prior dataset {prior} (--prior-root)"] = folder.resolve()
    for name, folder in protected.items():
        if _overlaps(root, folder):
            raise SBRError(
                f"The output folder {root} would overwrite the input: it is, holds or lies inside the {name} "
                f"at {folder}, which retrieval never modifies. Choose an --output-root outside it."
            )
    if repo_id == opts.repo_id:
        raise SBRError(f"The output repo id equals the input's ({repo_id}); choose another --output-repo-id.")
    return repo_id, root


@contextmanager
def _timed(timings: dict[str, float], name: str) -> Iterator[None]:
    start = time.perf_counter()
    yield
    timings[name] = time.perf_counter() - start


def run_retrieve(opts: RetrieveOptions) -> RetrieveOutcome | None:
    """Runs the whole pipeline: load, embed, search, and (unless a dry run) write the output dataset.

    Launched as several processes (``accelerate launch``), all of them compute the camera features by
    episode shards (:mod:`.distributed`) and only process 0 goes on; the others return None.
    """
    started = time.perf_counter()
    opts.validate()
    group = launched_group(opts.device)
    target = None if opts.dry_run or (group and group.rank) else handle_target(opts)
    timings: dict[str, float] = {}
    with _timed(timings, "load"):
        sources = read_sources(opts)
        shard_stats = embed_shards(sources, opts, group) if group else {}
        if group and group.rank:
            return None
        pool = handle_load(opts, sources)
    _add_shard_stats(pool.camera_stats, shard_stats)
    _split_camera_time(timings, pool.camera_stats)
    with _timed(timings, "world_model"):
        latents, training = handle_embed(pool, opts)
    opts, delta_choice = handle_delta_choice(pool, latents, opts)
    results = handle_search(pool, latents, opts)
    timings["search"] = sum(sum(r.seconds.values()) for r in results.values())
    report = handle_report(pool, training, results, opts)
    report.delta_selection = None if delta_choice is None else delta_choice.to_dict()
    outcome = RetrieveOutcome(
        results=results,
        segments=[],
        output_root=None,
        output_repo_id=opts.output_repo_id or f"{opts.repo_id}_sbr",
        report=report,
        num_expert_episodes=len(pool.expert_episodes),
        num_expert_frames=len(pool.expert_rows),
        num_imperfect_frames=len(pool.imperfect_rows),
        imperfect_episode=pool.episode_index[pool.imperfect_rows],
        imperfect_frame=pool.frame_index[pool.imperfect_rows],
    )
    if target is None:
        report.timings_s = _rounded(timings)
        return outcome
    outcome.output_repo_id, outcome.output_root = target.repo_id, target.root
    result = results[opts.deltas[0]]
    episodes, outcome.segments = handle_output_episodes(pool, result, opts)
    _add_output_to_report(report, pool, result, episodes, outcome.segments, target, opts)
    arrays = _frame_arrays(pool, latents, result, opts.deltas[0])
    handle_write(target, pool, episodes, report, arrays, opts, timings, started)
    if opts.push_to_hub:
        outcome.push_error = handle_push(target, report, opts)
    return outcome


def _add_shard_stats(camera_stats: dict, shard_stats: dict) -> None:
    """Adds what process 0 spent on its shard of the camera features (its load then hit the cache)."""
    for key, value in shard_stats.items():
        camera_stats[key] = value if key == "processes" else camera_stats.get(key, 0) + value


def _split_camera_time(timings: dict[str, float], camera_stats: dict) -> None:
    """Moves the camera frames' decode and encode time out of ``load`` into phases of their own, so
    ``timings_s`` reads load, decode, features, world_model, search, write, total. Decoding counts the time
    the encoder waited for frames (decoding that overlapped encoding in workers costs no time)."""
    decode = float(camera_stats.get("decode_wait_s", 0.0))
    encode = float(camera_stats.get("encode_s", 0.0))
    timings["load"] = max(0.0, timings["load"] - decode - encode)
    timings["decode"], timings["features"] = decode, encode


class OutputTarget(NamedTuple):
    """Where the output goes: its repo id, its folder, and the parent folders created for it (removed if
    the run fails)."""

    repo_id: str
    root: Path
    created_parents: list[Path]


def handle_target(opts: RetrieveOptions) -> OutputTarget:
    """The output repo id and folder, checked before any work: leftovers of killed runs on it are cleaned
    up, and the folder must be new (or ``--force``) and creatable."""
    repo_id, root = resolve_output(opts)
    recover_leftovers(root)
    return OutputTarget(repo_id, root, check_output_location(root, opts.force))


def read_sources(opts: RetrieveOptions) -> list[SourceData]:
    """The source dataset, then the expert dataset when there is one, then the priors; each checked to
    match the source's features and fps (after ``--camera-map``/``--joint-map``)."""
    main = read_source(load_lerobot_dataset(opts.repo_id, opts.root, opts.revision))
    others = [(opts.expert_repo_id, opts.expert_root, "--expert-root", "expert dataset")] * bool(
        opts.expert_repo_id
    )
    for i, repo in enumerate(opts.prior_repo_id or []):
        root = opts.prior_root[i] if opts.prior_root else None
        others.append((repo, root, "--prior-root", f"prior dataset {prior_name(i + 1)}"))
    cameras = parse_name_map(opts.camera_map, "--camera-map")
    joints = parse_name_map(opts.joint_map, "--joint-map")
    sources = [main]
    for repo, root, flag, what in others:
        dataset = load_lerobot_dataset(repo, root, flag=flag)
        check_same_features(main.dataset, dataset, what, cameras, joints)
        source = read_source(dataset)
        source.key_map = output_key_map(dataset, cameras)
        sources.append(source)
    return sources


def handle_load(opts: RetrieveOptions, sources: list[SourceData]) -> Pool:
    """Picks the expert and the imperfect episodes of the datasets :func:`read_sources` read and computes
    the camera features; returns them as one pool of rows."""
    expert_source, expert_episodes, imperfect_episodes, kept = _chosen_episodes(opts, sources)
    rows = [np.isin(s.episode_index, kept[i]) if i in kept else None for i, s in enumerate(sources)]
    kind, cameras, stats, images = _add_camera_blocks(sources, opts.image, rows)
    # A source that keeps no row has no camera blocks, so its states are left out before they are joined.
    states = [s.states if r is None or r.any() else None for s, r in zip(sources, rows, strict=True)]
    pool = Pool(
        sources=sources,
        expert_source=expert_source,
        expert_episodes=list(expert_episodes),
        imperfect_episodes=imperfect_episodes,
        source=_rows([np.full(len(s.episode_index), i, np.int8) for i, s in enumerate(sources)], rows),
        episode_index=_rows([s.episode_index for s in sources], rows),
        frame_index=_rows([s.frame_index for s in sources], rows),
        states=_rows(states, rows),
        actions=_rows([s.actions for s in sources], rows),
        images=images,
        image_kind=kind,
        cameras=cameras,
        camera_stats=stats,
        priors=sorted(kept),
        prior_episodes=kept,
    )
    logger.debug(
        "Pool: %d rows from %d dataset(s), %d expert, %d imperfect; cameras %s (%s)",
        len(pool.source),
        len(sources),
        len(pool.expert_rows),
        len(pool.imperfect_rows),
        cameras,
        kind,
    )
    return pool


def _chosen_episodes(
    opts: RetrieveOptions, sources: list[SourceData]
) -> tuple[int, list[int], list[int], dict[int, list[int]]]:
    """The expert source and its expert episodes, the main dataset's imperfect episodes and, per prior, the
    episodes ``--prior-tasks`` keeps.

    Raises:
        SBRError: There is no imperfect episode to retrieve from.
    """
    main = sources[MAIN_SOURCE]
    expert_source = EXPERT_SOURCE if opts.expert_repo_id else MAIN_SOURCE
    if opts.expert_repo_id:
        expert_episodes, imperfect_episodes = sources[EXPERT_SOURCE].episodes, main.episodes
    else:
        expert_episodes = select_expert_episodes(
            main, opts.expert_episodes, opts.expert_task, opts.expert_success_key
        )
        imperfect_episodes = [ep for ep in main.episodes if ep not in set(expert_episodes)]
    tasks = {t for ep in expert_episodes for t in sources[expert_source].episode_tasks.get(ep, [])}
    first_prior = len(sources) - len(opts.prior_repo_id or [])
    kept = {
        i: prior_episodes(sources[i], opts.prior_tasks, tasks, prior_name(i - first_prior + 1))
        for i in range(first_prior, len(sources))
    }
    if not imperfect_episodes and not any(kept.values()):
        raise SBRError(
            f"All {len(expert_episodes)} episodes are expert, so there is no imperfect data to retrieve "
            "from. Select fewer expert episodes, add imperfect ones, or retrieve from other datasets "
            "with --prior-repo-id (episodes of other tasks need --prior-tasks all)."
        )
    return expert_source, expert_episodes, imperfect_episodes, kept


def _rows(arrays: list[np.ndarray | None], rows: list[np.ndarray | None] | None = None) -> np.ndarray:
    """The arrays of each source, one after the other, each cut to its ``rows`` (a mask; None: every row);
    a source that keeps no row is left out (its array may be None). One whole source: no copy."""
    rows = rows or [None] * len(arrays)
    parts = [a if r is None else a[r] for a, r in zip(arrays, rows, strict=True) if r is None or r.any()]
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


def prior_episodes(source: SourceData, rule: list[str], expert_tasks: set[str], name: str) -> list[int]:
    """The episodes of a prior that ``--prior-tasks`` keeps: ``same`` (the default) those with one of the
    expert episodes' tasks, ``all`` every one, else those with one of the given task strings."""
    if rule == ["all"]:
        return list(source.episodes)
    wanted = expert_tasks if rule == ["same"] else set(rule)
    kept = [ep for ep in source.episodes if wanted & set(source.episode_tasks.get(ep, []))]
    if len(kept) < len(source.episodes):
        logger.info(
            "Prior %s (%s): %d of its %d episodes have the task(s) %s (--prior-tasks %s)%s",
            name,
            source.dataset.repo_id,
            len(kept),
            len(source.episodes),
            sorted(wanted)[:3],
            " ".join(rule),
            "; retrieve from the others with --prior-tasks all" if rule == ["same"] else "",
        )
    return kept


def _add_camera_blocks(
    sources: list[SourceData], options: ImageFeatureOptions, rows: list[np.ndarray | None]
) -> tuple[str, list[str], dict, np.ndarray | None]:
    """Computes each source's camera features and adds them to its state blocks; ``scratch`` frames stay
    beside the states instead, for the world model's conv encoder. A source that keeps no row (``rows``, as
    for :func:`_rows`) is not decoded.

    Returns:
        The kind, the camera keys, the cache statistics summed over the sources, and the scratch frames
        of every kept row, (N, cameras, 3, s, s), or None.
    """
    active = [r is None or bool(r.any()) for r in rows]
    features = [camera_features(s, options) if a else None for s, a in zip(sources, active, strict=True)]
    stats: dict = {}
    for f in filter(None, features):
        for key, value in f.stats.items():
            stats[key] = stats.get(key, 0) + value
    kind, keys = features[0].kind, list(features[0].blocks)  # every source's blocks in the main's order
    if kind == "scratch":
        frames = [None if f is None else np.stack([f.blocks[k] for k in keys], axis=1) for f in features]
        return kind, keys, stats, _rows(frames, rows)
    for source, f in zip(sources, features, strict=True):
        if f is not None:
            source.blocks.extend((k, f.blocks[k]) for k in keys)
    return kind, keys, stats, None


def handle_embed(pool: Pool, opts: RetrieveOptions) -> tuple[np.ndarray, TrainingLog | None]:
    """Standardises the states and actions and embeds every row: world-model latents for SBR (with
    ``--encoder``), the standardised states themselves for ILID.

    Returns:
        The embedding of every row, (N, D), and the world model's training log (None without training).
    """
    states, actions = pool.standardized
    if opts.method == "ilid":
        if pool.images is not None:
            raise SBRError(
                "--method ilid classifies state vectors; use --image-features r3m18/resnet18/none."
            )
        return states, None
    if opts.encoder == "none" and pool.images is not None:
        raise SBRError(
            "--encoder none searches on the raw states, which cannot hold scratch image features; use "
            "--encoder world_model or autoencoder, or --image-features r3m18/resnet18/none."
        )
    latents, _, training = embed(
        states,
        actions,
        pool.training_episodes,
        opts.encoder,
        opts.world_model,
        opts.device,
        opts.progress,
        pool.images,
    )
    return latents, training


def handle_delta_choice(
    pool: Pool, latents: np.ndarray, opts: RetrieveOptions
) -> tuple[RetrieveOptions, DeltaChoice | None]:
    """With ``--delta auto``: δ chosen from the data alone (:mod:`lerobot_sbr.engine.delta_selection`),
    returned in options whose ``deltas`` hold it instead of ``auto``; else the options as they are."""
    if AUTO_DELTA not in opts.deltas:
        return opts, None
    e, o = pool.expert_rows, pool.imperfect_rows
    config = AutoDeltaConfig(criterion=opts.delta_criterion, seed=opts.world_model.seed)
    if config.criterion == "expert_spread":
        choice = choose_by_expert_spread(latents[e], pool.training_episodes[e], latents[o], config)
    else:
        states, actions = pool.standardized
        choice = choose_by_holdout(
            (latents[e], latents[o]),
            (states[e], states[o]),
            (actions[e], actions[o]),
            (pool.training_episodes[e], pool.training_episodes[o]),
            opts.search_config(config.candidates[0]),
            config,
        )
    logger.info("--delta auto (%s): δ = %g", choice.criterion, choice.delta)
    deltas = list(dict.fromkeys(choice.delta if d == AUTO_DELTA else d for d in opts.deltas))
    return dataclasses.replace(opts, deltas=deltas), choice


def handle_search(pool: Pool, latents: np.ndarray, opts: RetrieveOptions) -> dict[float, SearchResult]:
    """Runs the backward search for each δ (or the ILID selection, in which δ plays no part: its threshold
    is ``--ilid-threshold``) from the expert rows through the imperfect ones."""
    expert = latents[pool.expert_rows]
    imperfect = latents[pool.imperfect_rows]
    episodes = pool.training_episodes[pool.imperfect_rows]
    if opts.method == "ilid":
        result = ilid_select(expert, imperfect, episodes, opts.ilid_config(), opts.progress)
        return dict.fromkeys(opts.deltas, result)
    return {
        delta: backward_search(expert, imperfect, episodes, opts.search_config(delta))
        for delta in opts.deltas
    }


def handle_report(
    pool: Pool, training: TrainingLog | None, results: dict[float, SearchResult], opts: RetrieveOptions
) -> RetrievalReport:
    """The report of the run so far: sources, expert selection, counts, parameters and search results."""
    expert_selection = ("expert_episodes", "expert_task", "expert_repo_id", "expert_success_key")
    return RetrievalReport(
        lerobot_sbr_version=__version__,
        created=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        source={
            "repo_id": opts.repo_id,
            "root": str(Path(pool.main.dataset.root).resolve()),
            "revision": opts.revision,
            "num_episodes": len(pool.main.episodes),
            "num_frames": int(len(pool.main.episode_index)),
        },
        expert_source=(
            {"repo_id": opts.expert_repo_id, "root": str(Path(pool.experts.dataset.root).resolve())}
            if pool.expert_source == EXPERT_SOURCE
            else None
        ),
        sources=_source_entries(pool, opts),
        expert_selection={key: getattr(opts, key) for key in expert_selection},
        expert_episodes=[int(e) for e in pool.expert_episodes],
        imperfect_episodes=[int(e) for e in pool.imperfect_episodes],
        num_expert_frames=int(len(pool.expert_rows)),
        num_imperfect_frames=int(len(pool.imperfect_rows)),
        state_blocks={name: block.shape[1] for name, block in pool.main.blocks},
        image_features={
            "kind": pool.image_kind,
            "cameras": pool.cameras,
            "scratch_frames": None if pool.images is None else list(pool.images.shape[1:]),
            "cache": _camera_stats_summary(pool.camera_stats),
        },
        parameters=_parameters(opts),
        world_model_training=training.to_dict() if training else None,
        search={str(delta): _search_summary(result) for delta, result in results.items()},
        versions=_versions(),
    )


def _source_entries(pool: Pool, opts: RetrieveOptions) -> list[dict]:
    """The report's ``sources``: every dataset read, by the index of the ``source`` arrays."""
    entries = []
    for i, (source, name) in enumerate(zip(pool.sources, pool.source_names, strict=True)):
        entry = {"index": i, "name": name, "role": pool.source_role(i), "repo_id": source.dataset.repo_id}
        entry["root"] = str(Path(source.dataset.root).resolve())
        entry["revision"] = opts.revision if i == MAIN_SOURCE else None
        entry["num_episodes"] = len(source.episodes)
        entry["num_frames"] = int(len(source.episode_index))
        if source.key_map:
            entry["camera_map"] = dict(source.key_map)
        if i in pool.priors:
            entry["episodes_used"] = len(pool.prior_episodes[i])
            entry["prior_tasks"] = list(opts.prior_tasks)
        entries.append(entry)
    return entries


def _camera_stats_summary(stats: dict) -> dict:
    """The camera stats, rounded, with frames/s of decoding (per decoding process) and of encoding."""
    summary = {k: round(v, 3) if isinstance(v, float) else v for k, v in stats.items()}
    for stage in ("decode", "encode"):
        if stats.get(f"{stage}_s"):
            summary[f"{stage}_fps"] = round(stats["frames"] / stats[f"{stage}_s"], 1)
    return summary


def _parameters(opts: RetrieveOptions) -> dict:
    """The report's ``parameters``: every option that shapes the result."""
    return {
        "delta": opts.deltas[0] if len(opts.deltas) == 1 else opts.deltas,
        "k": opts.k,
        "gamma": opts.gamma,
        "search": opts.search,
        "search_backend": opts.search_backend,
        "action_agreement": opts.action_agreement,
        "method": opts.method,
        "encoder": opts.encoder if opts.method == "sbr" else None,
        "ilid_threshold": opts.ilid_threshold if opts.method == "ilid" else None,
        "world_model": config_dict(opts.world_model),
        "context_before": opts.context_before,
        "context_after": opts.context_after,
        "device": opts.device,
        "for_unweighted_policy": opts.for_unweighted_policy,
        "reencode": opts.reencode,
    }


def _check_retrieved(result: SearchResult, opts: RetrieveOptions) -> None:
    """Raises :class:`SBRError` with what to change when the search retrieved nothing to write."""
    if result.num_retrieved > 0:
        return
    if opts.method == "ilid":
        raise SBRError(
            f"--method ilid selects nothing: {int(result.expert_like.sum())} imperfect frame(s) score above "
            f"--ilid-threshold {opts.ilid_threshold} (highest score {result.d_max:.3g}). Lower the threshold."
        )
    raise SBRError(
        f"δ={opts.deltas[0]} retrieves nothing: {int(result.expert_like.sum())} imperfect frame(s) are "
        f"within the radius {result.radius:.4g} of the expert states, and none of them has a predecessor "
        "that is not itself that close. Lower --delta, or compare values first with "
        "`lerobot-sbr retrieve ... --dry-run --delta 0.9 0.95 0.98`; if every imperfect episode starts "
        "expert-like, there is nothing before them to retrieve."
    )


def handle_output_episodes(
    pool: Pool, result: SearchResult, opts: RetrieveOptions
) -> tuple[list[OutputEpisode], list[Segment]]:
    """The episodes to write: every expert episode whole (weight 1) and each retrieved segment with its
    context padding (weights γ^step, 0 for context), interleaved by :func:`order_output_episodes` so a
    fractional split keeps both kinds.

    Returns:
        The output episodes in order and the retrieved segments (one output episode each; ``source`` and
        ``source_episode`` say which dataset and episode it comes from).
    """
    _check_retrieved(result, opts)
    _apply_action_agreement(pool, result, opts)
    names = pool.source_names
    experts = pool.experts
    episodes = []
    for ep in pool.expert_episodes:
        n = experts.episode_lengths[ep]
        steps, weights = np.full(n, EXPERT_STEP, np.int64), np.ones(n, np.float32)
        episodes.append(
            OutputEpisode(
                experts, names[pool.expert_source], ep, 0, n - 1, steps, weights, "expert", pool.expert_source
            )
        )
    rows = pool.imperfect_rows
    episode, frame = pool.training_episodes[rows], pool.frame_index[rows]
    segments = group_segments(
        result.step, pool.numbered_lengths(), episode, frame, opts.context_before, opts.context_after
    )
    step_by_frame: dict[int, dict[int, int]] = {}
    for row in np.flatnonzero(result.retrieved):
        step_by_frame.setdefault(int(episode[row]), {})[int(frame[row])] = int(result.step[row])
    padded_frames = sum(seg.length for seg in segments)
    if opts.for_unweighted_policy:
        segments = retrieved_runs(segments, step_by_frame)
        logger.info(
            "--for-unweighted-policy: %d context frame(s) left out, %d segment(s) after splitting at holes",
            padded_frames - sum(seg.length for seg in segments),
            len(segments),
        )
    weight_by_frame = _per_episode_frames(episode, frame, result.weight, pool.numbered_lengths())
    by_source = []
    for seg in segments:
        _, steps, _ = segment_frame_labels(seg, step_by_frame[seg.source_episode], opts.gamma)
        weights = np.where(steps >= 0, weight_by_frame[seg.source_episode][seg.start : seg.end + 1], 0.0)
        source, ep = pool.split_episode(seg.source_episode)
        episodes.append(
            OutputEpisode(
                pool.sources[source],
                names[source],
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


def _apply_action_agreement(pool: Pool, result: SearchResult, opts: RetrieveOptions) -> None:
    """With ``--action-agreement``, multiplies ``result.weight`` (the one source of the retrieved frames'
    weights: the output's ``sbr.weight`` and what ``inspect`` shows) by each frame's action agreement with
    the experts."""
    rows = pool.imperfect_rows
    if not opts.action_agreement:
        return
    states, actions = pool.standardized
    e = pool.expert_rows
    factor = action_agreement(states[e], actions[e], states[rows], actions[rows])
    result.weight = (result.weight * factor).astype(np.float32)
    kept = factor[result.retrieved]
    logger.info(
        "--action-agreement: retrieved frames keep %.0f%% of their weight on average (median factor %.2f)",
        100 * float(kept.mean()) if len(kept) else 0.0,
        float(np.median(kept)) if len(kept) else 0.0,
    )


def _add_output_to_report(
    report: RetrievalReport,
    pool: Pool,
    result: SearchResult,
    episodes: list[OutputEpisode],
    segments: list[Segment],
    target: OutputTarget,
    opts: RetrieveOptions,
) -> None:
    """Adds what the output holds to ``report``: segments, expert episodes, per-episode counts, totals, and
    which policies use the weights (with ``--for-unweighted-policy``, what leaving context out costs)."""
    expert_at, segment_at = output_episode_numbers(episodes)
    names = pool.source_names
    report.segments = [
        {"output_episode": segment_at[i], **seg.to_dict(), "source_name": names[seg.source]}
        for i, seg in enumerate(segments)
    ]
    experts = [e for e in episodes if e.kind == "expert"]
    report.expert_output_episodes = [
        {
            "output_episode": expert_at[i],
            "source": e.source_name,
            "source_episode": int(e.source_episode),
            "length": e.length,
        }
        for i, e in enumerate(experts)
    ]
    report.per_source_episode = _per_episode_counts(pool, result, segments)
    report.retrieved_by_source = _retrieved_by_source(pool, result, segments)
    report.output = {
        "repo_id": target.repo_id,
        "root": str(target.root),
        "num_episodes": len(episodes),
        "num_frames": int(sum(e.length for e in episodes)),
        "weighted_policies": list(WEIGHTED_POLICIES),
        "flavour": "unweighted" if opts.for_unweighted_policy else "weighted",
        "context_frames": int(sum(int((e.weights == 0).sum()) for e in episodes)),
    }
    if opts.for_unweighted_policy:
        report.output["unweighted_cost"] = (
            "no weight-0 context frames: the last frames of each segment train with padded action chunks "
            "(action_is_pad), there is no observation history before a segment, and retrieved frames count "
            "as much as expert frames (γ^k is not applied by a policy that ignores sbr.weight)."
        )


def _frame_arrays(pool: Pool, latents: np.ndarray, result: SearchResult, delta: float) -> RetrievalArrays:
    """Everything `lerobot-sbr inspect` shows, so it recomputes nothing and loads no model."""
    return RetrievalArrays(
        latents=latents.astype(np.float32),
        source=pool.source,
        episode_index=pool.episode_index,
        frame_index=pool.frame_index,
        is_expert=pool.is_expert,
        imperfect_rows=pool.imperfect_rows,
        f_values=result.f_values,
        step=result.step,
        weight=result.weight,
        expert_like=result.expert_like,
        radius=np.float64(result.radius),
        delta=np.float64(delta),
    )


def handle_write(
    target: OutputTarget,
    pool: Pool,
    episodes: list[OutputEpisode],
    report: RetrievalReport,
    arrays: RetrievalArrays,
    opts: RetrieveOptions,
    timings: dict[str, float],
    started: float,
) -> None:
    """Writes the dataset, the report, the frame arrays, the figures and the card into a staging folder,
    then moves it to the output folder (nothing is left behind on an error).

    Args:
        target: The output repo id and folder, and the parent folders created for it.
        pool: The rows; the expert source's dataset is the template of the output's features.
        episodes: The output episodes, in order.
        report: The report; gets the timings before it is saved.
        arrays: The per-frame arrays.
        opts: The run's options (``force``, ``progress``).
        timings: Seconds per step so far; gets ``write`` and ``total``.
        started: When the run started (``time.perf_counter``).
    """
    repo_id, root, created_parents = target
    written = time.perf_counter()
    with staged_output(root, opts.force, created_parents) as stage:
        dataset = write_dataset(repo_id, stage, episodes, pool.experts, opts.progress, reencode=opts.reencode)
        timings["write"] = time.perf_counter() - written
        timings["total"] = time.perf_counter() - started
        report.timings_s = _rounded(timings)
        report.save(stage)
        arrays.save(stage)
        write_report_figures(stage, report, arrays)
        write_card(stage, report, dataset.meta.info, report.output["repo_id"])
    logger.debug("Wrote %d episodes of %s to %s", len(episodes), repo_id, root)


def handle_push(target: OutputTarget, report: RetrievalReport, opts: RetrieveOptions) -> str | None:
    """Uploads the written dataset to the hub with its card (``--private``, ``--branch``).

    Returns:
        None, or what went wrong (offline, no token, no permission...): the local output stays as written.
    """
    from lerobot.datasets import LeRobotDataset

    repo_id, root, _ = target
    try:
        dataset = LeRobotDataset(repo_id, root=root)
        dataset.push_to_hub(branch=opts.branch, private=opts.private, **push_to_hub_kwargs(report))
        push_card(root, repo_id, opts.branch)
    except Exception as e:  # huggingface_hub raises many kinds: offline, HTTP, auth, repo errors
        hint = (
            "unset HF_HUB_OFFLINE and retry"
            if "offline" in f"{type(e).__name__} {e}".lower()
            else "check the network and `huggingface-cli login`"
        )
        return (
            f"--push-to-hub could not upload {root} as {repo_id}: {type(e).__name__}: {e}. The dataset is "
            f"written locally; {hint}, then upload it with `huggingface-cli upload {repo_id} {root} "
            "--repo-type dataset`."
        )
    return None


def _rounded(timings: dict[str, float]) -> dict[str, float]:
    return {k: round(v, 3) for k, v in timings.items()}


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
        "backend": result.backend,
        "agreement_with_exact": None if result.agreement is None else dataclasses.asdict(result.agreement),
    }


def _per_episode_counts(pool: Pool, result: SearchResult, segments: list[Segment]) -> dict:
    """Frames, retrieved, expert-like and segments per imperfect episode, keyed ``<episode>`` for the main
    dataset and ``<name>:<episode>`` for a prior."""
    numbered = pool.training_episodes[pool.imperfect_rows]
    names = pool.source_names
    out: dict[str, dict] = {}
    for number in np.unique(numbered):
        mask = numbered == number
        source, ep = pool.split_episode(number)
        steps = result.step[mask]
        out[str(ep) if source == MAIN_SOURCE else f"{names[source]}:{ep}"] = {
            "frames": int(mask.sum()),
            "retrieved": int((steps >= 0).sum()),
            "expert_like": int(result.expert_like[mask].sum()),
            "segments": sum(1 for s in segments if (s.source, s.source_episode) == (source, ep)),
        }
    return out


def _retrieved_by_source(pool: Pool, result: SearchResult, segments: list[Segment]) -> dict:
    """Per source that has imperfect frames: its imperfect frames, retrieved frames and segments."""
    source = pool.source[pool.imperfect_rows]
    out = {}
    for index in np.unique(source):
        mask = source == index
        out[pool.source_names[int(index)]] = {
            "imperfect_frames": int(mask.sum()),
            "retrieved": int((result.step[mask] >= 0).sum()),
            "segments": sum(1 for s in segments if s.source == index),
        }
    return out


def _versions() -> dict:
    """The report's ``versions``, from the package metadata; torch's comes from torch itself, as its
    metadata lacks the local build tag (``2.11.0`` for ``2.11.0+cu130``)."""
    import torch

    found = package_versions(("lerobot_policy_sbr", "lerobot", "torch", "numpy"))
    return {
        "lerobot_sbr": found["lerobot_policy_sbr"],
        "lerobot": found["lerobot"],
        "torch": torch.__version__,
        "numpy": found["numpy"],
        "python": found["python"],
    }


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
        "weight-0 context frames too (retrieve with --for-unweighted-policy for them)."
    )


def _delta_choice_lines(selection: dict | None) -> list[str]:
    """What ``--delta auto`` compared and chose (nothing for a fixed δ)."""
    if not selection:
        return []
    what = "held-out action MSE" if selection["criterion"] == "holdout" else "|radius - expert radius|"
    scores = ", ".join(f"{d}: {v:.4g}" for d, v in selection["scores"].items())
    chosen = selection["delta"]
    return [f"--delta auto ({selection['criterion']}, {what} per candidate: {scores}) chose δ={chosen:g}."]


def summary_lines(outcome: RetrieveOutcome) -> list[str]:
    """A human-readable summary of a run (dry run: per δ)."""
    lines = [
        f"Expert: {outcome.num_expert_episodes} episodes, {outcome.num_expert_frames} frames; imperfect: "
        f"{outcome.num_imperfect_frames} frames."
    ]
    lines += _delta_choice_lines(outcome.report.delta_selection)
    lines.append(f"{'delta':>7} {'radius':>10} {'expert-like':>11} {'total':>7}  retrieved per step")
    for delta, r in outcome.results.items():
        lines.append(
            f"{delta:>7} {r.radius:>10.4g} {int(r.expert_like.sum()):>11d} {r.num_retrieved:>7d}  {r.counts}"
        )
    if outcome.output_root is not None:
        out = outcome.report["output"]
        lines.append(
            f"Segments: {len(outcome.segments)} from "
            f"{len({(s.source, s.source_episode) for s in outcome.segments})} imperfect episodes."
        )
        by_source = outcome.report.get("retrieved_by_source", {})
        if len(by_source) > 1:
            lines.append(
                "Retrieved frames by dataset: "
                + ", ".join(
                    f"{name} {c['retrieved']} of {c['imperfect_frames']}" for name, c in by_source.items()
                )
            )
        lines.append(
            f"Wrote {out['num_episodes']} episodes ({out['num_frames']} frames) to {outcome.output_root} "
            f"as {outcome.output_repo_id}; report: {outcome.output_root / REPORT_NAME}"
        )
        lines.append(weights_line(out.get("flavour") == "unweighted"))
        policy = "act" if out.get("flavour") == "unweighted" else "act_sbr"
        lines.append(
            f"Next: lerobot-train --dataset.repo_id={outcome.output_repo_id} "
            f"--dataset.root={outcome.output_root} --policy.type={policy} --policy.push_to_hub=false"
        )
    return lines
