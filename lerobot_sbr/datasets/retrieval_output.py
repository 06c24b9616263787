"""The files `lerobot-sbr retrieve` writes beside its output dataset (the card: ``dataset_card``).

One owner for the on-disk format, as ``LeRobotDatasetMetadata`` owns ``meta/``:

- :class:`RetrievalReport` is ``sbr_report.json``: every parameter, counts, segments, timings, versions.
- :class:`RetrievalArrays` is ``sbr_frames.npz``: latents, F values, steps and weights of every frame, so
  ``inspect`` and the benchmarks recompute nothing.

Both are dataclasses with ``save``/``load``; both also read like the JSON object / npz they hold
(``report["segments"]``, ``arrays["latents"]``), so code and tests that take a plain mapping work unchanged.
"""

from __future__ import annotations

import json
import struct
import zipfile
import zlib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from lerobot_sbr.constants import ARRAYS_NAME, REPORT_NAME

# The card text moved to lerobot_sbr.datasets.dataset_card; re-exported for existing imports.
from lerobot_sbr.errors import SBRError, StaleOutputError

MAIN_SOURCE = 0  # rows of the source dataset (``source`` column of the arrays)
EXPERT_SOURCE = 1  # rows of a separate expert dataset (--expert-repo-id)
# Priors (--prior-repo-id) follow, after the expert dataset when there is one: the report's ``sources``
# lists every dataset with its index, name and role.
MAIN_ROLE, EXPERT_ROLE, PRIOR_ROLE = "main", "expert", "prior"

_UNSET: Any = object()  # a report key a run did not write (a dry run writes no segments or output)


class _FieldMapping(Mapping):
    """Read access by field name, over the fields that are set."""

    def _present(self) -> list[str]:
        return [f.name for f in fields(self) if getattr(self, f.name) is not _UNSET]  # type: ignore[arg-type]

    def __getitem__(self, key: str) -> Any:
        if key not in self._present():
            raise KeyError(key)
        return getattr(self, key)

    def __iter__(self) -> Iterator[str]:
        return iter(self._present())

    def __len__(self) -> int:
        return len(self._present())


@dataclass(eq=False)
class RetrievalReport(_FieldMapping):
    """``sbr_report.json``: how an output was made. Keys are written in field order.

    Attributes:
        lerobot_sbr_version: Version that wrote it.
        created: Local time of the run (ISO 8601).
        source: ``repo_id``, ``root``, ``revision``, ``num_episodes``, ``num_frames`` of the source dataset.
        expert_source: ``repo_id`` and ``root`` of a separate expert dataset, or None.
        sources: Every dataset read, by the index the arrays' ``source`` and the output's
            ``sbr.source_dataset`` hold: ``index``, ``name``, ``role``, ``repo_id``, ``root``,
            ``num_episodes``, ``num_frames`` (main first, then the expert dataset, then the priors).
        expert_selection: The expert rule the run used (``expert_episodes``, ``expert_task``, ...).
        expert_episodes: Expert episode indices (in the expert dataset when there is one).
        imperfect_episodes: Imperfect episode indices of the source dataset (priors: all their episodes).
        num_expert_frames: Frames in the expert episodes.
        num_imperfect_frames: Frames in the imperfect episodes.
        state_blocks: Width of each state block, by name.
        image_features: Kind, cameras, scratch frame shape and the feature-cache statistics.
        parameters: Every retrieval parameter (``delta``, ``k``, ``gamma``, ``method``, ``world_model``...).
        world_model_training: The world model's training log, or None.
        search: Per δ (as a string): radius, d_min, d_max, counts per step, seconds.
        delta_selection: With ``--delta auto``: the criterion, its value per candidate δ and the chosen δ;
            None for a fixed δ.
        versions: Package versions.
        segments: The retrieved segments with their output episode (not in a dry run).
        expert_output_episodes: Where each expert episode went in the output (not in a dry run).
        per_source_episode: Frames, retrieved, expert-like and segments per imperfect episode (keyed by
            episode for the main dataset, ``<name>:<episode>`` for a prior).
        retrieved_by_source: Per source with imperfect frames (by name): imperfect frames, retrieved frames
            and segments.
        output: ``repo_id``, ``root``, ``num_episodes``, ``num_frames`` of the output.
        timings_s: Seconds per phase.
    """

    lerobot_sbr_version: str = _UNSET
    created: str = _UNSET
    source: dict = _UNSET
    expert_source: dict | None = _UNSET
    sources: list[dict] = _UNSET
    expert_selection: dict = _UNSET
    expert_episodes: list[int] = _UNSET
    imperfect_episodes: list[int] = _UNSET
    num_expert_frames: int = _UNSET
    num_imperfect_frames: int = _UNSET
    state_blocks: dict = _UNSET
    image_features: dict = _UNSET
    parameters: dict = _UNSET
    world_model_training: dict | None = _UNSET
    search: dict = _UNSET
    delta_selection: dict | None = _UNSET
    versions: dict = _UNSET
    segments: list[dict] = _UNSET
    expert_output_episodes: list[dict] = _UNSET
    per_source_episode: dict = _UNSET
    retrieved_by_source: dict = _UNSET
    output: dict = _UNSET
    timings_s: dict = _UNSET
    extra: dict = field(default_factory=dict)  # keys of another version, kept on a round trip

    REQUIRED = ("source", "parameters", "segments", "expert_episodes", "imperfect_episodes")

    def to_dict(self) -> dict:
        """The JSON object, in field order (unset keys left out)."""
        return {k: getattr(self, k) for k in self if k != "extra"} | dict(self.extra)

    def _present(self) -> list[str]:
        return [k for k in super()._present() if k != "extra"]

    @classmethod
    def from_dict(cls, values: Mapping) -> RetrievalReport:
        """A report from its JSON object; keys this version does not know go to ``extra``."""
        known = {f.name for f in fields(cls)} - {"extra"}
        return cls(
            **{k: v for k, v in values.items() if k in known},
            extra={k: v for k, v in values.items() if k not in known},
        )

    def save(self, folder: str | Path) -> Path:
        """Writes ``sbr_report.json`` into ``folder``; returns its path."""
        path = Path(folder) / REPORT_NAME
        path.write_text(json.dumps(self.to_dict(), indent=2))
        return path

    @classmethod
    def load(cls, folder: str | Path) -> RetrievalReport:
        """Reads ``sbr_report.json`` of ``folder`` with clear errors (it must exist)."""
        path = Path(folder) / REPORT_NAME
        try:
            values = json.loads(path.read_text())
        except PermissionError as e:
            raise SBRError(f"{path} cannot be read: permission denied; fix its permissions.") from e
        except (OSError, json.JSONDecodeError, UnicodeDecodeError) as e:
            raise SBRError(f"{path} cannot be read ({e}); re-run `lerobot-sbr retrieve`.") from e
        if not isinstance(values, dict):
            raise SBRError(
                f"{path} is not a retrieval report (not a JSON object); re-run `lerobot-sbr retrieve`."
            )
        missing = [k for k in cls.REQUIRED if k not in values]
        if missing:
            raise SBRError(
                f"{path} lacks {missing}: it is not a (complete) retrieval report. Re-run "
                "`lerobot-sbr retrieve`."
            )
        return cls.from_dict(values)

    @property
    def method(self) -> str:
        """``sbr`` (the backward search) or ``ilid`` (the discriminator baseline)."""
        return method_of(self)

    @property
    def search_summary(self) -> dict:
        """The search entry of the δ the output was written with."""
        return self.search[str(self.parameters["delta"])]


def method_of(report: Mapping) -> str:
    """``sbr`` or ``ilid``, from a report or any mapping with its ``parameters``."""
    return str(report.get("parameters", {}).get("method") or "sbr")


def prior_name(number: int) -> str:
    """The name of the ``number``-th prior dataset (from 1): ``p1``, ``p2``, ..."""
    return f"p{number}"


def source_entries(report: Mapping) -> list[dict]:
    """The datasets a retrieval read, by source index: the report's ``sources``, or (reports written before
    there were priors) the main dataset and any separate expert dataset.

    Each entry has ``index``, ``name`` (``main``, ``expert``, ``p1``...), ``role`` (``main``, ``expert``,
    ``prior``) and the dataset's ``repo_id`` and ``root`` (``revision`` for the main one).
    """
    if report.get("sources"):
        return [dict(e) for e in report["sources"]]
    entries = [{"index": MAIN_SOURCE, "name": MAIN_ROLE, "role": MAIN_ROLE, **dict(report.get("source", {}))}]
    if report.get("expert_source"):
        entries.append(
            {"index": EXPERT_SOURCE, "name": EXPERT_ROLE, "role": EXPERT_ROLE, **report["expert_source"]}
        )
    return entries


def segment_source(segment: Mapping) -> int:
    """The source index of a report segment (segments of reports before priors: the main dataset)."""
    return int(segment.get("source", MAIN_SOURCE))


def segments_of(report: Mapping, episode: int, source: int = MAIN_SOURCE) -> list[dict]:
    """The report's segments of one episode of one source dataset, by start frame."""
    return sorted(
        (
            s
            for s in report.get("segments", [])
            if int(s["source_episode"]) == episode and segment_source(s) == source
        ),
        key=lambda s: int(s["start"]),
    )


def expert_output_episode(report: Mapping, source: int, episode: int) -> int | None:
    """The output episode holding an expert episode, when the report says."""
    name = next((e["name"] for e in source_entries(report) if int(e["index"]) == source), None)
    for e in report.get("expert_output_episodes", []):
        if e.get("source") == name and int(e["source_episode"]) == episode:
            return int(e["output_episode"])
    return None


@dataclass(eq=False)
class RetrievalArrays(_FieldMapping):
    """``sbr_frames.npz``: every frame's latent and labels. Rows are the source dataset's frames, then (with
    a separate expert dataset) the expert dataset's, then each prior's; the per-imperfect-frame arrays
    follow ``imperfect_rows``.

    Attributes:
        latents: Embedding of every row, (N, D) float32.
        source: Source index per row (``MAIN_SOURCE``, ``EXPERT_SOURCE``, then priors), (N,).
        episode_index: Episode of each row in its dataset, (N,).
        frame_index: Frame of each row in its episode, (N,).
        is_expert: Expert rows, (N,).
        imperfect_rows: Rows of the imperfect frames, (N_o,).
        f_values: The criterion (F for SBR) per step run and imperfect frame, (steps, N_o).
        step: Retrieval step per imperfect frame, -1 when not retrieved, (N_o,).
        weight: Weight per imperfect frame, (N_o,).
        expert_like: Criterion above the threshold at step 0, (N_o,).
        radius: The latent radius δ fixes (0-d; NaN in outputs of versions that did not store it).
        delta: δ (0-d).
    """

    latents: np.ndarray
    source: np.ndarray
    episode_index: np.ndarray
    frame_index: np.ndarray
    is_expert: np.ndarray
    imperfect_rows: np.ndarray
    f_values: np.ndarray
    step: np.ndarray
    weight: np.ndarray
    expert_like: np.ndarray
    radius: np.ndarray
    delta: np.ndarray

    OPTIONAL = ("radius",)

    def save(self, folder: str | Path) -> Path:
        """Writes ``sbr_frames.npz`` (compressed) into ``folder``; returns its path."""
        path = Path(folder) / ARRAYS_NAME
        np.savez_compressed(path, **dict(self))
        return path

    @classmethod
    def required(cls) -> list[str]:
        """Arrays every output has."""
        return [f.name for f in fields(cls) if f.name not in cls.OPTIONAL]

    @classmethod
    def load(cls, folder: str | Path) -> RetrievalArrays:
        """Reads ``sbr_frames.npz`` of ``folder`` into memory, checked for completeness and row counts."""
        path = Path(folder) / ARRAYS_NAME
        try:
            with np.load(path) as npz:
                values = {k: npz[k] for k in npz.files}
        except PermissionError as e:
            raise SBRError(f"{path} cannot be read: permission denied; fix its permissions.") from e
        except (
            OSError,
            ValueError,
            EOFError,
            NotImplementedError,
            struct.error,
            zipfile.BadZipFile,
            zlib.error,
        ) as e:
            raise StaleOutputError(f"{path} is damaged ({e}); write the output again.") from e
        missing = [k for k in cls.required() if k not in values]
        if missing:
            raise StaleOutputError(
                f"{path} lacks {missing}: it was written by an older lerobot-sbr; write the output again."
            )
        values.setdefault("radius", np.float64(np.nan))
        n = len(values["latents"])
        for key in ("source", "episode_index", "frame_index", "is_expert"):
            if len(values[key]) != n:
                raise SBRError(f"{path} is inconsistent ({key} has {len(values[key])} rows, latents {n}).")
        return cls(**{f.name: values[f.name] for f in fields(cls)})
