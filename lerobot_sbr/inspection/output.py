"""Reading a `lerobot-sbr retrieve` output back: its report, its per-frame arrays and its source datasets.

Nothing is recomputed: the per-frame labels (expert / retrieved at step k / reached / rejected) come from the
arrays `retrieve` stored in ``sbr_frames.npz``.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from lerobot_sbr.constants import (
    ARRAYS_NAME,
    CONTEXT_STEP,
    EXPERT_STEP,
    REPORT_NAME,
    SOURCE_DATASET_KEY,
    SOURCE_EPISODE_KEY,
    SOURCE_FRAME_KEY,
    STEP_KEY,
    WEIGHT_KEY,
)
from lerobot_sbr.datasets.retrieval_output import (
    EXPERT_ROLE,
    EXPERT_SOURCE,
    MAIN_ROLE,
    MAIN_SOURCE,
    PRIOR_ROLE,
    RetrievalArrays,
    RetrievalReport,
    method_of,
    source_entries,
)
from lerobot_sbr.episode_ranges import expand_ranges, parse_ranges
from lerobot_sbr.errors import DatasetFolderError, SBRError, StaleOutputError

logger = logging.getLogger(__name__)

# Frame classes (also Rerun class ids): expert, retrieved at step k (RETRIEVED + k), reached (F > δ at the
# last step run, not retrieved), rejected (neither), and context (written inside a segment, not retrieved;
# only the segment lanes use it, the latent map shows those frames as reached or rejected).
REJECTED = 0
REACHED = 1
CONTEXT = 2
EXPERT = 3
RETRIEVED = 10

EXPERT_COLOR = (44, 160, 44)
REACHED_COLOR = (120, 180, 240)
REJECTED_COLOR = (150, 150, 150)
CONTEXT_COLOR = (95, 95, 95)
THRESHOLD_COLOR = (214, 39, 40)
CURRENT_COLOR = (255, 255, 255)
# matplotlib's "plasma" between 0.1 and 0.95 (purple to yellow): retrieval step 0 .. K-1.
_STEP_ANCHORS = np.array(
    [
        (65, 4, 157),
        (106, 0, 168),
        (143, 13, 164),
        (177, 42, 144),
        (204, 71, 120),
        (225, 100, 98),
        (242, 132, 75),
        (252, 166, 54),
        (248, 205, 37),
    ],
    dtype=np.float64,
)


def step_color(step: int, num_steps: int) -> tuple[int, int, int]:
    """The colour of retrieval step ``step`` of ``num_steps`` (purple for step 0 to yellow for the last)."""
    t = 0.0 if num_steps <= 1 else min(max(step / (num_steps - 1), 0.0), 1.0)
    pos = t * (len(_STEP_ANCHORS) - 1)
    i = min(int(pos), len(_STEP_ANCHORS) - 2)
    frac = pos - i
    rgb = _STEP_ANCHORS[i] * (1 - frac) + _STEP_ANCHORS[i + 1] * frac
    return tuple(int(round(c)) for c in rgb)


def class_color(class_id: int, num_steps: int) -> tuple[int, int, int]:
    """The colour of a frame class (see the module constants)."""
    if class_id >= RETRIEVED:
        return step_color(class_id - RETRIEVED, num_steps)
    return {
        EXPERT: EXPERT_COLOR,
        REACHED: REACHED_COLOR,
        REJECTED: REJECTED_COLOR,
        CONTEXT: CONTEXT_COLOR,
    }[class_id]


def class_label(class_id: int) -> str:
    """A short name of a frame class."""
    if class_id >= RETRIEVED:
        return f"retrieved at step {class_id - RETRIEVED}"
    return {EXPERT: "expert", REACHED: "reached", REJECTED: "rejected", CONTEXT: "context"}[class_id]


@dataclass
class FrameTable:
    """Per-frame labels of every row of ``sbr_frames.npz`` (source frames, then any expert-dataset frames).

    Attributes:
        source: Source index of the report's ``sources`` (0 the source dataset, then a separate expert
            dataset, then the priors); shape (N,).
        episode: Episode index in that dataset; shape (N,).
        frame: Frame index within the episode; shape (N,).
        is_expert: Expert frame; shape (N,).
        step: Retrieval step, -1 where not retrieved (and for expert frames); shape (N,).
        weight: 1 for expert frames, γ^k for frames retrieved at step k, 0 otherwise; shape (N,).
        criterion: The criterion per step run (F for SBR), NaN for expert frames; shape (steps_run, N).
        expert_like: Criterion above the threshold at step 0; shape (N,).
        category: Frame class (``EXPERT``, ``RETRIEVED + k``, ``REACHED``, ``REJECTED``); shape (N,).
        threshold: δ for SBR (the ILID baseline: its probability threshold).
        num_steps: Steps that retrieved frames (the last retrieving step + 1); step colours span them.
        source_episode: ``sbr.source_episode`` per row, when read from an output's columns; else None.
        source_frame: ``sbr.source_frame`` per row, when read from an output's columns; else None.
    """

    source: np.ndarray
    episode: np.ndarray
    frame: np.ndarray
    is_expert: np.ndarray
    step: np.ndarray
    weight: np.ndarray
    criterion: np.ndarray
    expert_like: np.ndarray
    category: np.ndarray
    threshold: float
    num_steps: int
    source_episode: np.ndarray | None = None
    source_frame: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.source)

    @cached_property
    def _rows_by_episode(self) -> dict[tuple[int, int], np.ndarray]:
        order = np.lexsort((self.frame, self.episode, self.source))
        keys = np.stack([self.source[order], self.episode[order]], axis=1)
        cuts = np.flatnonzero(np.any(keys[1:] != keys[:-1], axis=1)) + 1
        return {
            (int(keys[group[0], 0]), int(keys[group[0], 1])): order[group]
            for group in np.split(np.arange(len(order)), cuts)
            if len(group)
        }

    def episode_rows(self, source: int, episode: int) -> np.ndarray:
        """Rows of one episode, in frame order (empty if it is not there)."""
        return self._rows_by_episode.get((int(source), int(episode)), np.zeros(0, dtype=np.int64))

    def episodes(self) -> list[tuple[int, int]]:
        """Every ``(source, episode)`` present, the source dataset's first."""
        return sorted(self._rows_by_episode)


def frame_table(arrays: Mapping[str, np.ndarray], report: Mapping) -> FrameTable:
    """Labels every frame from the arrays `retrieve` stores (no recomputation).

    A frame is *reached* when its criterion exceeds the threshold at the last step run and it was not
    retrieved (it is expert-like, or within the radius of the frames retrieved before the last step).

    Args:
        arrays: The contents of ``sbr_frames.npz`` (a dict or the loaded ``NpzFile``).
        report: The contents of ``sbr_report.json``.
    """
    n = len(arrays["latents"])
    imperfect = np.asarray(arrays["imperfect_rows"], dtype=np.int64)
    f_values = np.asarray(arrays["f_values"], dtype=np.float64)
    if f_values.ndim != 2 or f_values.shape[1] != len(imperfect) or len(arrays["step"]) != len(imperfect):
        raise SBRError(
            f"{ARRAYS_NAME} is inconsistent: f_values has shape {f_values.shape} and step "
            f"{np.shape(arrays['step'])} for {len(imperfect)} imperfect frames. Re-run "
            "`lerobot-sbr retrieve`."
        )
    is_expert = np.asarray(arrays["is_expert"], dtype=bool)
    step = np.full(n, -1, dtype=np.int64)
    step[imperfect] = np.asarray(arrays["step"], dtype=np.int64)
    weight = is_expert.astype(np.float32)
    weight[imperfect] = np.asarray(arrays["weight"], dtype=np.float32)
    criterion = np.full((len(f_values), n), np.nan)
    criterion[:, imperfect] = f_values
    expert_like = np.zeros(n, dtype=bool)
    expert_like[imperfect] = np.asarray(arrays["expert_like"], dtype=bool)
    threshold = criterion_threshold(report, arrays)
    category = np.full(n, REJECTED, dtype=np.int64)
    if len(f_values):
        reached = np.zeros(n, dtype=bool)
        reached[imperfect] = f_values[-1] > threshold
        category[reached | expert_like] = REACHED
    category[step >= 0] = RETRIEVED + step[step >= 0]
    category[is_expert] = EXPERT
    unlabelled = ~is_expert
    unlabelled[imperfect] = False
    if unlabelled.any():
        logger.warning("%d frame(s) are neither expert nor imperfect; shown as rejected.", unlabelled.sum())
    return FrameTable(
        source=np.asarray(arrays["source"], dtype=np.int64),
        episode=np.asarray(arrays["episode_index"], dtype=np.int64),
        frame=np.asarray(arrays["frame_index"], dtype=np.int64),
        is_expert=is_expert,
        step=step,
        weight=weight,
        criterion=criterion,
        expert_like=expert_like,
        category=category,
        threshold=threshold,
        num_steps=int(step.max()) + 1 if (step >= 0).any() else 1,
    )


def criterion_threshold(report: Mapping, arrays: Mapping[str, np.ndarray]) -> float:
    """The threshold the criterion is compared with: δ, or the ILID baseline's probability threshold."""
    if method_of(report) == "ilid":
        return float(report["parameters"].get("ilid_threshold", 0.5))
    return float(np.asarray(arrays["delta"]))


def criterion_names(report: Mapping) -> tuple[str, str]:
    """Short and long names of the per-frame criterion and its threshold symbol, for plots."""
    if method_of(report) == "ilid":
        return "p(expert)", "threshold"
    return "F", "δ"


def latent_name(report: Mapping) -> str:
    """What the stored latents are."""
    if method_of(report) == "ilid":
        return "standardised states"
    encoder = report.get("parameters", {}).get("encoder", "world_model")
    return {"world_model": "world-model latents", "autoencoder": "autoencoder latents"}.get(
        encoder, "standardised states"
    )


SBR_COLUMNS = (WEIGHT_KEY, STEP_KEY, SOURCE_EPISODE_KEY, SOURCE_FRAME_KEY)  # every output has these
ALL_SBR_COLUMNS = (*SBR_COLUMNS, SOURCE_DATASET_KEY)  # outputs since --prior-repo-id also this one


@dataclass
class RetrievalOutput:
    """A retrieval output folder read back.

    Attributes:
        root: The output dataset's folder.
        report: ``sbr_report.json`` (from the columns: a minimal report, see :func:`load_columns_output`).
        arrays: ``sbr_frames.npz``, loaded into memory; None when only the dataset's columns are left.
        columns: The frame table read from the output's ``sbr.*`` columns (with ``arrays`` None).
    """

    root: Path
    report: RetrievalReport
    arrays: RetrievalArrays | None = field(repr=False)
    columns: FrameTable | None = field(default=None, repr=False)

    @property
    def from_columns(self) -> bool:
        """True when ``sbr_report.json``/``sbr_frames.npz`` are gone and the table comes from the columns
        (rows are then the output's own frames: no criterion, no latents, no imperfect episodes)."""
        return self.arrays is None

    @cached_property
    def table(self) -> FrameTable:
        """Per-frame labels (computed on first use)."""
        if self.columns is not None:
            return self.columns
        return frame_table(self.arrays, self.report)


def resolve_output_root(target: str, root: str | None = None) -> Path:
    """The folder of a retrieval output given as a folder, or as a repo id (with ``--root``, or cached).

    Args:
        target: A local folder, or the output's repo id.
        root: The folder of ``target`` when it is a repo id (like ``--root`` of the other commands).
    """
    if root is not None:
        path = Path(root).expanduser()
        if not path.exists():
            raise SBRError(f"--root {path} does not exist; pass the folder `lerobot-sbr retrieve` wrote.")
        return path
    path = Path(target).expanduser()
    if path.exists():
        return path
    from lerobot.utils.constants import HF_LEROBOT_HOME

    cached = Path(HF_LEROBOT_HOME) / target
    if cached.exists():
        return cached
    raise SBRError(
        f"{target} is neither a folder nor a dataset in the LeRobot cache ({cached}). Pass the folder "
        "`lerobot-sbr retrieve` wrote (it prints it at the end), or the repo id with --root FOLDER."
    )


def load_retrieval_output(root: str | Path) -> RetrievalOutput:
    """Reads ``sbr_report.json`` and ``sbr_frames.npz`` of a retrieval output, with clear errors.

    Raises:
        SBRError: The folder is not a retrieval output, or its files are damaged or from an older version.
    """
    root = Path(root)
    report_path, arrays_path = root / REPORT_NAME, root / ARRAYS_NAME
    if not root.is_dir():
        raise SBRError(f"{root} is not a folder; pass the folder `lerobot-sbr retrieve` wrote.")
    if not report_path.exists():
        what = (
            "a LeRobotDataset, but not one `lerobot-sbr retrieve` wrote"
            if (root / "meta" / "info.json").exists()
            else "not a LeRobotDataset"
        )
        raise SBRError(
            f"{root} is {what}: it has no {REPORT_NAME}. `lerobot-sbr inspect` shows a retrieval output: run "
            "`lerobot-sbr retrieve` on the dataset and pass the folder it writes (default <root>_sbr)."
        )
    report = RetrievalReport.load(root)
    if not arrays_path.exists():
        raise SBRError(
            f"{root} has a {REPORT_NAME} but no {ARRAYS_NAME} (the latents and F values inspect shows); "
            "it was written by an older lerobot-sbr. Re-run `lerobot-sbr retrieve` with --force."
        )
    try:
        arrays = RetrievalArrays.load(root)
    except StaleOutputError as e:  # the I/O layer names no command line
        raise SBRError(f"{e} Re-run `lerobot-sbr retrieve` with --force.") from e
    return RetrievalOutput(root, report, arrays)


def load_source_datasets(
    output: RetrievalOutput,
    source_root: str | None = None,
    expert_root: str | None = None,
    prior_roots: dict[str, str] | None = None,
) -> dict[int, object]:
    """Opens the datasets the retrieval read (the source, a separate expert dataset, the priors).

    Each is checked against the stored arrays (same episodes and frames), so frames, states and actions
    line up with the labels.

    Args:
        output: The retrieval output.
        source_root: Where the source dataset is now, if it moved (default: the report's path).
        expert_root: Where a separate expert dataset is now, if it moved.
        prior_roots: Where priors are now, by name (``p1``...), for those that moved.

    Returns:
        ``SourceData`` (see ``lerobot_sbr.datasets.reading``) by source index (the report's ``sources``).
    """
    moved = {MAIN_ROLE: source_root, EXPERT_ROLE: expert_root, **(prior_roots or {})}
    unknown = sorted(set(prior_roots or {}) - {e["name"] for e in source_entries(output.report)})
    if unknown:
        names = [e["name"] for e in source_entries(output.report) if e["role"] == PRIOR_ROLE]
        raise SBRError(
            f"--prior-root names {unknown}, which this retrieval does not have; its priors: {names}."
        )
    return {
        int(entry["index"]): _open_source(output, entry, moved.get(entry["name"]))
        for entry in source_entries(output.report)
    }


def _open_source(output: RetrievalOutput, entry: dict, override: str | None):
    """One dataset of the retrieval, opened and checked against the arrays' rows of its index."""
    from lerobot_sbr.datasets.reading import load_lerobot_dataset, read_source

    name, role = entry["name"], entry["role"]
    flag = {MAIN_ROLE: "--source-root ", EXPERT_ROLE: "--expert-root "}.get(role, f"--prior-root {name}=")
    what = {MAIN_ROLE: "source dataset", EXPERT_ROLE: "expert dataset"}.get(role, f"prior dataset {name}")
    repo_id = entry.get("repo_id")
    root = Path(override) if override else Path(entry["root"]) if entry.get("root") else None
    if root is None or not root.exists():
        raise SBRError(
            f"The {what} of this retrieval ({repo_id}, at {root}) is missing: {root} does not exist. "
            f"inspect reads camera frames, states and actions from it. Restore it there, or pass its "
            f"new location with {flag}FOLDER."
        )
    try:
        dataset = load_lerobot_dataset(repo_id, root, entry.get("revision"))
    except DatasetFolderError as e:  # the I/O layer names no flag: this is the one that gives the folder
        instead = f"; then pass {flag}{e.use_instead}" if e.use_instead is not None else ""
        raise SBRError(
            f"The {what} of this retrieval cannot be opened: {e} ({flag}FOLDER gives its folder{instead}.)"
        ) from e
    except SBRError as e:
        raise SBRError(f"The {what} of this retrieval cannot be opened: {e}") from e
    key_map = dict(entry.get("feature_map") or entry.get("camera_map") or {})  # output key -> the dataset's
    data = read_source(dataset, key_map)
    data.key_map = key_map
    rows = np.asarray(output.arrays["source"]) == int(entry["index"])
    episode = np.asarray(output.arrays["episode_index"])[rows]
    frame = np.asarray(output.arrays["frame_index"])[rows]
    used = np.isin(data.episode_index, np.unique(episode)) if entry["role"] == PRIOR_ROLE else slice(None)
    if (  # a prior's rows are those of the episodes --prior-tasks kept
        len(episode) != len(data.episode_index[used])
        or not np.array_equal(episode, data.episode_index[used])
        or not np.array_equal(frame, data.frame_index[used])
    ):
        raise SBRError(
            f"The {what} at {root} no longer matches this retrieval: it has {len(data.episode_index)} "
            f"frames in {len(data.episodes)} episodes, the retrieval read {len(episode)} frames in "
            f"{len(np.unique(episode))}. Pass the dataset it was run on with {flag}FOLDER, or re-run "
            "`lerobot-sbr retrieve`."
        )
    return data


def episode_prefix(entry: dict) -> str:
    """How ``--episodes`` and the timelines mark a dataset's episodes: nothing for the main dataset, ``e``
    for a separate expert dataset, ``p1:`` for the first prior."""
    return {MAIN_ROLE: "", EXPERT_ROLE: "e"}.get(entry["role"], f"{entry['name']}:")


def episode_names(report: Mapping) -> dict[int, str]:
    """The ``--episodes`` prefix of each source index of a report."""
    return {int(e["index"]): episode_prefix(e) for e in source_entries(report)}


def _selection_parts(text: str, prefixes: dict[int, str]) -> dict[int, list[str]]:
    """``--episodes`` split by dataset: ``'0-5,e1,p1:3-4'`` -> ``{0: ['0-5'], 1: ['1'], 2: ['3-4']}``."""
    by_prefix = {prefix: source for source, prefix in prefixes.items()}
    parts: dict[int, list[str]] = {}
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        prefix = part.split(":", 1)[0] + ":" if ":" in part else part[0].lower() if part[0] in "eE" else ""
        if prefix not in by_prefix:
            known = [p for p in prefixes.values() if p] or ["none"]
            raise SBRError(
                f"--episodes {text!r}: {part!r} names a dataset this retrieval does not have (prefixes: "
                f"{known}); write it like '0-5,9', 'e0-2' (expert dataset) or 'p1:0-3' (first prior)."
            )
        parts.setdefault(by_prefix[prefix], []).append(part[len(prefix) :])
    return parts


def parse_episode_selection(
    text: str | None, table: FrameTable, prefixes: dict[int, str] | None = None
) -> list[tuple[int, int]]:
    """Parses ``--episodes`` (``"0-5,9"``; ``"e0-2"`` for a separate expert dataset, ``"p1:0-3"`` for the
    first prior).

    Args:
        text: The list, or None for every episode.
        table: The frame table (what episodes exist).
        prefixes: The prefix of each source index (:func:`episode_names`); default main and expert.

    Returns:
        ``(source, episode)`` pairs, source dataset first, sorted.
    """
    available = table.episodes()
    if text is None:
        return available
    prefixes = prefixes or {MAIN_SOURCE: "", EXPERT_SOURCE: "e"}
    example = "'0-5,9' (source episodes; 'e0-2' for a separate expert dataset, 'p1:0-3' for a prior)"
    chosen: set[tuple[int, int]] = set()
    parts = _selection_parts(text, prefixes)
    if not parts:
        raise SBRError(f"--episodes {text!r} is empty; write it like '0-5,9'.")
    for source, texts in parts.items():
        present = {e for s, e in available if s == source}
        ranges = parse_ranges(",".join(texts), "--episodes", example)
        chosen.update((source, e) for e in expand_ranges(ranges, present))
    unknown = sorted(chosen - set(available))
    if unknown:
        names = [f"{prefixes.get(s, '')}{e}" for s, e in unknown[:10]]
        held = _episodes_held(available, prefixes)
        raise SBRError(f"--episodes names {names}, which this retrieval does not have; it has {held}.")
    return sorted(chosen)


def _episodes_held(available: list[tuple[int, int]], prefixes: dict[int, str]) -> str:
    """``episodes 0-9 (and e0-e2, p1:0-p1:6)``: the episode range of each dataset, for messages."""
    ranges = []
    for source in sorted({s for s, _ in available}):
        eps = [e for s, e in available if s == source]
        p = prefixes.get(source, "")
        what = "expert-dataset episodes " if p == "e" else ""
        ranges.append(f"{what}{p}{min(eps)}-{p}{max(eps)}")
    if not ranges:
        return "no episodes"
    main = MAIN_SOURCE in {s for s, _ in available}
    head = f"episodes {ranges[0]}" if main else "no episodes"
    rest = ranges[1:] if main else ranges
    return head + (f" (and {', '.join(rest)})" if rest else "")


def has_sbr_columns(root: str | Path) -> bool:
    """Whether the LeRobotDataset at ``root`` has every ``sbr.*`` column a retrieval output writes."""
    import json

    info = Path(root) / "meta" / "info.json"
    try:
        features = json.loads(info.read_text()).get("features", {})
    except (OSError, ValueError):
        return False
    return all(key in features for key in SBR_COLUMNS)


def columns_frame_table(step: np.ndarray, weight: np.ndarray, episode: np.ndarray, frame: np.ndarray):
    """The frame table of an output's own frames, from its ``sbr.step`` and ``sbr.weight`` columns.

    Expert frames (step -1) are ``EXPERT``, retrieved ones (k >= 0) ``RETRIEVED + k``, context frames (step
    -2, weight 0) ``CONTEXT``. There is no criterion (its shape is ``(0, N)``) and nothing is expert-like.
    """
    n = len(step)
    is_expert = step == EXPERT_STEP
    category = np.full(n, CONTEXT, dtype=np.int64)
    category[is_expert] = EXPERT
    category[step >= 0] = RETRIEVED + step[step >= 0]
    unknown = ~is_expert & (step < 0) & (step != CONTEXT_STEP)
    if unknown.any():
        logger.warning("%d frame(s) have an unknown sbr.step; shown as context.", int(unknown.sum()))
    return FrameTable(
        source=np.full(n, MAIN_SOURCE, dtype=np.int64),
        episode=episode,
        frame=frame,
        is_expert=is_expert,
        step=np.where(step >= 0, step, -1),
        weight=weight.astype(np.float32),
        criterion=np.zeros((0, n)),
        expert_like=np.zeros(n, dtype=bool),
        category=category,
        threshold=float("nan"),
        num_steps=int(step.max()) + 1 if (step >= 0).any() else 1,
    )


def load_columns_output(root: str | Path, repo_id: str | None = None) -> tuple[RetrievalOutput, dict]:
    """Reads a retrieval output whose side files are gone (``lerobot-edit-dataset`` keeps only the dataset)
    from its ``sbr.*`` columns; the output's own frames stand in for the source datasets.

    Args:
        root: The output dataset's folder.
        repo_id: Its repo id, if known (default: the folder name).

    Returns:
        The output (``from_columns`` True) and ``{MAIN_SOURCE: SourceData}`` of the output dataset itself.
    """
    from lerobot_sbr.datasets.reading import load_lerobot_dataset, read_source

    root = Path(root)
    dataset = load_lerobot_dataset(repo_id or f"local/{root.name}", root)
    data = read_source(dataset)
    hf, n = dataset.hf_dataset, len(data.episode_index)
    values = hf.with_format("numpy", columns=list(SBR_COLUMNS))[:]
    col = {k: np.asarray(values[k]).reshape(n) for k in SBR_COLUMNS}
    step = col[STEP_KEY].astype(np.int64)
    table = columns_frame_table(step, col[WEIGHT_KEY], data.episode_index, data.frame_index)
    table.source_episode = col[SOURCE_EPISODE_KEY].astype(np.int64)
    table.source_frame = col[SOURCE_FRAME_KEY].astype(np.int64)
    experts = sorted({int(e) for e in data.episode_index[table.is_expert]})
    report = RetrievalReport(
        source={"repo_id": repo_id or root.name, "root": str(root)},
        parameters={"method": "sbr"},
        segments=[],
        expert_episodes=experts,
        imperfect_episodes=[],
        output={"repo_id": repo_id or root.name, "root": str(root)},
        extra={"from_columns": True},
    )
    logger.warning(
        "%s has no %s/%s (lerobot-edit-dataset does not carry them): showing what the dataset's sbr.* "
        "columns hold, without F curves or the latent map.",
        root,
        REPORT_NAME,
        ARRAYS_NAME,
    )
    return RetrievalOutput(root, report, None, columns=table), {MAIN_SOURCE: data}
