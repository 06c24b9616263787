"""The report of a run (``sbr_report.json``): what was read and selected, the parameters, the search
results (:func:`build_report`), and what the output holds (:func:`add_output_to_report`)."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from lerobot_sbr import __version__
from lerobot_sbr.constants import WEIGHTED_POLICIES
from lerobot_sbr.datasets.reading import IMAGE_PREFIX
from lerobot_sbr.datasets.retrieval_output import EXPERT_SOURCE, MAIN_SOURCE, RetrievalReport
from lerobot_sbr.datasets.writing import OutputEpisode
from lerobot_sbr.engine.search import SearchConfig, SearchResult
from lerobot_sbr.engine.segments import Segment
from lerobot_sbr.engine.weight_share import weight_share
from lerobot_sbr.engine.world_model_training import TrainingLog, config_dict
from lerobot_sbr.retrieve.config import (
    DatasetConfig,
    EncoderConfig,
    ExperimentalConfig,
    ExpertConfig,
    ExpertDataset,
    ExpertEpisodes,
    ExpertSuccessKey,
    ExpertTask,
    IlidMethod,
    MethodConfig,
    OutputConfig,
)
from lerobot_sbr.retrieve.output_order import output_episode_numbers
from lerobot_sbr.retrieve.policy_context import policy_context, policy_shape
from lerobot_sbr.retrieve.pool import Pool
from lerobot_sbr.retrieve.stages import DeltaRun
from lerobot_sbr.versions import package_versions

UNWEIGHTED_COST = (
    "no weight-0 context frames: the last frames of each segment train with padded action chunks "
    "(action_is_pad), there is no observation history before a segment, and retrieved frames count "
    "as much as expert frames (γ^k is not applied by a policy that ignores sbr.weight)."
)


@dataclasses.dataclass(frozen=True)
class RunParameters:
    """The parts of the config that shape the result, as the report's ``parameters`` records them."""

    search: SearchConfig
    method: MethodConfig
    encoder: EncoderConfig
    output: OutputConfig
    experimental: ExperimentalConfig
    device: str
    seed: int

    def to_dict(self, deltas: list[float]) -> dict:
        ilid = isinstance(self.method, IlidMethod)
        return {
            "delta": deltas[0] if len(deltas) == 1 else deltas,
            "k": self.search.k,
            "gamma": self.search.gamma,
            "search": self.search.mode,
            "search_backend": self.search.backend,
            "action_agreement": self.experimental.action_agreement,
            "auto_delta": self.experimental.auto_delta,
            "normalization_stats": self.experimental.normalization_stats,
            "method": self.method.type,
            "encoder": None if ilid else self.encoder.type,
            "ilid_threshold": self.method.threshold if ilid else None,
            "world_model": config_dict(self.encoder.world_model(self.seed)),
            "seed": self.seed,
            "policy": self.output.policy,
            "policy_defaults": policy_defaults(self.output.policy),
            "context_before": self.output.context_before,
            "context_after": self.output.context_after,
            "device": self.device,
            "for_unweighted_policy": self.output.for_unweighted_policy,
            "reencode": self.output.reencode,
        }


def policy_defaults(policy: str) -> dict:
    """The context ``policy``'s config defaults need, and what of them sets it (for the card)."""
    before, after = policy_context(policy)
    return {"context_before": before, "context_after": after, "shape": policy_shape(policy)}


def expert_selection(expert: ExpertConfig) -> dict:
    """The report's ``expert_selection``: the rule's value under its old key, the others None."""
    return {
        "expert_episodes": expert.episodes if isinstance(expert, ExpertEpisodes) else None,
        "expert_task": expert.task if isinstance(expert, ExpertTask) else None,
        "expert_repo_id": expert.repo_id if isinstance(expert, ExpertDataset) else None,
        "expert_success_key": expert.key if isinstance(expert, ExpertSuccessKey) else None,
        "type": expert.type,
    }


def build_report(
    pool: Pool,
    training: TrainingLog | None,
    runs: list[DeltaRun],
    dataset: DatasetConfig,
    expert: ExpertConfig,
    prior_tasks: list[str],
    parameters: RunParameters,
) -> RetrievalReport:
    """The report of the run so far: sources, expert selection, counts, parameters and search results."""
    return RetrievalReport(
        lerobot_sbr_version=__version__,
        created=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        source={
            "repo_id": dataset.repo_id,
            "root": str(Path(pool.main.dataset.root).resolve()),
            "revision": dataset.revision,
            "exclude_episodes": dataset.exclude_episodes,
            "num_episodes": len(pool.main.episodes),
            "num_frames": int(len(pool.main.episode_index)),
        },
        expert_source=(
            {"repo_id": expert.repo_id, "root": str(Path(pool.experts.dataset.root).resolve())}
            if pool.expert_source == EXPERT_SOURCE
            else None
        ),
        sources=_describe_sources(pool, dataset.revision, prior_tasks),
        expert_selection=expert_selection(expert),
        expert_episodes=[int(e) for e in pool.expert_episodes],
        imperfect_episodes=[int(e) for e in pool.imperfect_episodes],
        num_expert_frames=int(len(pool.expert_rows)),
        num_imperfect_frames=int(len(pool.imperfect_rows)),
        state_blocks={name: block.shape[1] for name, block in pool.main.blocks},
        image_features={
            "kind": pool.image_kind,
            "cameras": pool.cameras,
            "not_used": pool.unused_cameras,
            "scratch_frames": None if pool.images is None else list(pool.images.shape[1:]),
            "cache": _camera_stats_summary(pool.camera_stats),
        },
        parameters=parameters.to_dict([run.delta for run in runs]),
        world_model_training=training.to_dict() if training else None,
        search={str(run.delta): _search_summary(run.result) for run in runs},
        versions=_versions(),
    )


def _describe_sources(pool: Pool, revision: str | None, prior_tasks: list[str]) -> list[dict]:
    """The report's ``sources``: every dataset read, by the index of the ``source`` arrays."""
    entries = []
    for i, (source, name) in enumerate(zip(pool.sources, pool.source_names, strict=True)):
        entry = {"index": i, "name": name, "role": pool.source_role(i), "repo_id": source.dataset.repo_id}
        entry["root"] = str(Path(source.dataset.root).resolve())
        entry["revision"] = revision if i == MAIN_SOURCE else None
        entry["num_episodes"] = len(source.episodes)
        entry["num_frames"] = int(len(source.episode_index))
        if source.key_map:  # output key -> the dataset's own
            entry["feature_map"] = dict(source.key_map)
            cameras = {k: v for k, v in source.key_map.items() if k.startswith(IMAGE_PREFIX)}
            if cameras:
                entry["camera_map"] = cameras
        if i in pool.priors:
            entry["episodes_used"] = len(pool.prior_episodes[i])
            entry["prior_tasks"] = list(prior_tasks)
        entries.append(entry)
    return entries


def _camera_stats_summary(stats: dict) -> dict:
    """The camera stats, rounded, with frames/s of decoding (per decoding process) and of encoding."""
    summary = {k: round(v, 3) if isinstance(v, float) else v for k, v in stats.items()}
    for stage in ("decode", "encode"):
        if stats.get(f"{stage}_s"):
            summary[f"{stage}_fps"] = round(stats["frames"] / stats[f"{stage}_s"], 1)
    return summary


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


def add_output_to_report(
    report: RetrievalReport,
    pool: Pool,
    result: SearchResult,
    weight: np.ndarray,
    episodes: list[OutputEpisode],
    segments: list[Segment],
    repo_id: str,
    root: Path,
    unweighted: bool,
) -> None:
    """Adds what the output holds to ``report``: segments, expert episodes, per-episode counts, totals, and
    which policies use the weights (for an unweighted policy, what leaving context out costs).

    Args:
        report: The report so far.
        pool: The rows of the run.
        result: The search result the output was planned from.
        weight: The imperfect frames' weights as written.
        episodes: The output episodes, in order.
        segments: The retrieved segments, by source.
        repo_id: The output's repo id.
        root: The output's folder.
        unweighted: Whether the output is the unweighted flavour.
    """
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
        "repo_id": repo_id,
        "root": str(root),
        "num_episodes": len(episodes),
        "num_frames": int(sum(e.length for e in episodes)),
        "weighted_policies": list(WEIGHTED_POLICIES),
        "flavour": "unweighted" if unweighted else "weighted",
        "context_frames": int(sum(int((e.weights == 0).sum()) for e in episodes)),
        "retrieved_weight_share": round(weight_share(weight, sum(e.length for e in experts)), 4),
    }
    if unweighted:
        report.output["unweighted_cost"] = UNWEIGHTED_COST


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
