"""Every frame a retrieval run reads, as one table: :class:`Pool`, read from the main dataset, a separate
expert dataset and the priors (:func:`read_sources`), with the experts, the imperfect episodes and the camera
features chosen (:func:`handle_load`)."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from lerobot_sbr.datasets.camera_features import ImageFeatureOptions, camera_features
from lerobot_sbr.datasets.expert_episodes import select_expert_episodes
from lerobot_sbr.datasets.reading import (
    DEFAULT_KEYS,
    IMAGE_PREFIX,
    SourceData,
    load_lerobot_dataset,
    read_source,
)
from lerobot_sbr.datasets.retrieval_output import (
    EXPERT_ROLE,
    EXPERT_SOURCE,
    MAIN_ROLE,
    MAIN_SOURCE,
    PRIOR_ROLE,
    prior_name,
)
from lerobot_sbr.datasets.source_matching import check_same_features, output_names, renamed_keys
from lerobot_sbr.engine.standardize import BlockStandardizer, standardize_actions
from lerobot_sbr.errors import FeatureMismatchError, FeatureNotFoundError, SBRError
from lerobot_sbr.retrieve.config import (
    DatasetConfig,
    ExpertConfig,
    ExpertDataset,
    ExpertEpisodes,
    ExpertSuccessKey,
    ExpertTask,
    PriorsConfig,
)
from lerobot_sbr.retrieve.input_errors import (
    CAMERA_FLAGS,
    EXPERT_FLAGS,
    MAIN_FLAGS,
    flags_for,
    mismatch_worded,
)
from lerobot_sbr.retrieve.input_folders import check_cache_dir

logger = logging.getLogger(__name__)

MAX_TASKS_SHOWN = 5  # task strings of a prior an error lists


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
    def unused_cameras(self) -> dict[str, str]:
        """Every camera (video or image feature, by its output name) of the datasets read that the search
        does not use, with why: the output still holds it, and policies train on it."""
        unused: dict[str, str] = {}
        for source in self.sources:
            own_names = {output: own for output, own in source.key_map.items()}
            for key, ft in source.output_features.items():
                if ft.get("dtype") not in ("video", "image") or key in self.cameras or key in unused:
                    continue
                own = own_names.get(key, key)
                if not key.startswith(IMAGE_PREFIX):  # a camera mapped into observation.images.* is used
                    held = "" if own == key else f" (the output holds it as {key})"
                    unused[key] = (
                        f"stored as {own}{held}, outside {IMAGE_PREFIX}*, where the search reads cameras; "
                        f"--dataset.feature_map=[{own}={IMAGE_PREFIX}NAME] makes it one"
                    )
                elif self.image_kind == "none":
                    unused[key] = "camera features are off (--camera_features.type=none)"
                else:
                    unused[key] = "not in --camera_features.cameras"
        return unused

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

    @cached_property
    def numbered_lengths(self) -> dict[int, int]:
        """Frames of every episode, by its :attr:`training_episodes` number."""
        return {
            i * self._episode_offset + ep: n
            for i, s in enumerate(self.sources)
            for ep, n in s.episode_lengths.items()
        }


def read_sources(
    dataset: DatasetConfig, expert: ExpertConfig, priors: PriorsConfig, cache_dir: str | None = None
) -> list[SourceData]:
    """The source dataset, then the expert dataset when there is one, then the priors; each with its
    features named as the output names them (``dataset.feature_map``/``camera_map``/``joint_map``, applied to
    every dataset that has the name) and checked to match the source's features and fps. A ``cache_dir``
    (``--camera_features.cache_dir``) inside one of their folders is refused before any is read.

    Raises:
        SBRError: A dataset that cannot be read or does not match, or a rename whose name no dataset has.
    """
    check_cache_dir(cache_dir, dataset, expert, priors)
    renames, joints = dataset.renames(), dataset.joint_renames()
    with flags_for(MAIN_FLAGS):
        loaded = load_lerobot_dataset(
            dataset.repo_id, dataset.root, dataset.revision, exclude_episodes=dataset.exclude_episodes
        )
    main = _read_renamed(loaded, renames, joints, "source dataset")
    others = []
    if isinstance(expert, ExpertDataset):
        others.append((expert.repo_id, expert.root, "expert.root", "expert dataset"))
    for i, repo in enumerate(priors.repo_ids):
        others.append((repo, priors.root(i), "priors.roots", f"prior dataset {prior_name(i + 1)}"))
    sources = [main]
    for repo, root, key, what in others:
        with flags_for({"root": key}):
            other = load_lerobot_dataset(repo, root)
        key_map = renamed_keys(other.meta.features, renames, f"{what} ({repo})")
        try:
            check_same_features(
                main.dataset, other, what, joint_map=joints, main_features=main.features, key_map=key_map
            )
        except FeatureMismatchError as e:
            raise mismatch_worded(e) from e
        sources.append(_read_renamed(other, renames, joints, what))
    _check_renames_used(renames, sources)
    return sources


def _read_renamed(dataset, renames: dict[str, str], joints: dict[str, str], what: str) -> SourceData:
    """:func:`read_source` with the dataset's features renamed into the output's names; a missing state or
    action is worded with the flag that maps one."""
    key_map = renamed_keys(dataset.meta.features, renames, f"{what} ({dataset.repo_id})")
    try:
        return read_source(dataset, key_map, output_names(dataset.meta.features, key_map, joints))
    except FeatureNotFoundError as e:
        name = e.candidates[0] if e.candidates else "NAME"
        raise SBRError(
            f"{e} Map it with --dataset.feature_map=[{name}={e.feature}] (old: --feature-map "
            f"{name}={e.feature}); several go in one list, e.g. "
            "--dataset.feature_map=[observation.joint_positions=observation.state,actions=action]."
        ) from e


def _check_renames_used(renames: dict[str, str], sources: list[SourceData]) -> None:
    """Raises :class:`SBRError` for a rename whose name none of the datasets has (a typo would otherwise
    rename nothing, silently)."""
    present = set().union(*(s.dataset.meta.features for s in sources))
    unknown = sorted(k for k in renames if k not in present)
    if unknown:
        features = sorted(k for k in sources[MAIN_SOURCE].dataset.meta.features if k not in DEFAULT_KEYS)
        raise SBRError(
            f"--dataset.feature_map/--dataset.camera_map renames {unknown}, which no dataset of this run has "
            f"(the source dataset's features are {features}); fix the name or drop the pair."
        )


def handle_load(
    sources: list[SourceData], expert: ExpertConfig, priors: PriorsConfig, image: ImageFeatureOptions
) -> Pool:
    """Picks the expert and the imperfect episodes of the datasets :func:`read_sources` read and computes
    the camera features; returns them as one pool of rows."""
    expert_source, expert_episodes, imperfect_episodes, kept = _chosen_episodes(sources, expert, priors)
    rows = [np.isin(s.episode_index, kept[i]) if i in kept else None for i, s in enumerate(sources)]
    kind, cameras, stats, images = _add_camera_blocks(sources, image, rows)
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
    sources: list[SourceData], expert: ExpertConfig, priors: PriorsConfig
) -> tuple[int, list[int], list[int], dict[int, list[int]]]:
    """The expert source and its expert episodes, the main dataset's imperfect episodes and, per prior, the
    episodes ``--prior-tasks`` keeps.

    Raises:
        SBRError: There is no imperfect episode to retrieve from.
    """
    main = sources[MAIN_SOURCE]
    expert_source = EXPERT_SOURCE if isinstance(expert, ExpertDataset) else MAIN_SOURCE
    if isinstance(expert, ExpertDataset):
        expert_episodes, imperfect_episodes = sources[EXPERT_SOURCE].episodes, main.episodes
    else:
        with flags_for(EXPERT_FLAGS):
            expert_episodes = select_expert_episodes(
                main,
                expert.episodes if isinstance(expert, ExpertEpisodes) else None,
                expert.task if isinstance(expert, ExpertTask) else None,
                expert.key if isinstance(expert, ExpertSuccessKey) else None,
            )
        imperfect_episodes = [ep for ep in main.episodes if ep not in set(expert_episodes)]
    tasks = {t for ep in expert_episodes for t in sources[expert_source].episode_tasks.get(ep, [])}
    first_prior = len(sources) - len(priors.repo_ids)
    kept = {
        i: prior_episodes(sources[i], priors.tasks, tasks, prior_name(i - first_prior + 1))
        for i in range(first_prior, len(sources))
    }
    if not imperfect_episodes and not any(kept.values()):
        raise SBRError(
            f"All {len(expert_episodes)} episodes are expert, so there is no imperfect data to retrieve "
            "from. Select fewer expert episodes, add imperfect ones, or retrieve from other datasets "
            "with --priors.repo_ids (episodes of other tasks need --priors.tasks=[all])."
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
    if not kept:
        raise SBRError(_no_prior_episode(source, rule, wanted, name))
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


def _no_prior_episode(source: SourceData, rule: list[str], wanted: set[str], name: str) -> str:
    """The error for a prior of which ``priors.tasks`` keeps no episode: its tasks and what to pass."""
    own = sorted({t for tasks in source.episode_tasks.values() for t in tasks})
    shown = ", ".join(repr(t) for t in own[:MAX_TASKS_SHOWN]) + (
        f" and {len(own) - MAX_TASKS_SHOWN} more" if len(own) > MAX_TASKS_SHOWN else ""
    )
    what = f"the expert episodes' task(s) {sorted(wanted)}" if rule == ["same"] else "the task(s) given"
    return (
        f"--priors.tasks=[{','.join(rule)}] (--prior-tasks {' '.join(rule)}) keeps no episode of prior "
        f"{name} ({source.dataset.repo_id}): none of its {len(source.episodes)} episodes has {what}; its "
        f"tasks are {shown or 'none'}. Pass --priors.tasks=[all] (--prior-tasks all), or some of its task "
        "strings, or leave this prior out."
    )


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
    with flags_for(CAMERA_FLAGS):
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
