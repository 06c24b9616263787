"""Integrity checks of a LeRobotDataset before and after LeRobot opens it: the format version, the local
files (metadata, data columns and widths, the data and video files each episode needs, MP4 boxes) and the
agreement of the metadata with the stored frames. Every problem is an :class:`SBRError` naming the file and
the fix; a problem with the folder itself is a :class:`DatasetFolderError`, which the command layer words with
the flag that gave the folder (this layer names no command-line flag)."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lerobot_sbr.datasets.format_versions import old_format_error
from lerobot_sbr.episode_ranges import format_ranges
from lerobot_sbr.errors import DatasetFolderError, MissingFilesError, SBRError


def check_codebase_version(root: Path, repo_id: str | None = None) -> None:
    """Raises :class:`DatasetFolderError` unless ``root`` holds a LeRobotDataset of format v3.

    Not LeRobot's ``check_version_compatibility``: it lets newer major versions through, only warns on older
    minor ones, and raises ``NotImplementedError`` for formats before v2.1.
    """
    info_path = root / "meta" / "info.json"
    if not info_path.exists():
        raise DatasetFolderError(
            root,
            f"{root} is not a LeRobotDataset: {info_path} is missing. Pass the dataset folder itself (the "
            "one that holds meta/ and data/).",
        )
    info = read_json_file(info_path)
    try:
        version = info["codebase_version"]
    except (KeyError, TypeError) as e:
        raise SBRError(f"{info_path} is corrupt (no codebase_version); re-download or restore it.") from e
    if not str(version).startswith("v3"):
        raise old_format_error(root, str(version), repo_id)


def _unreadable(path: Path, e: OSError) -> SBRError:
    """The error for a dataset file that exists but cannot be opened (a permission problem is not corrupt)."""
    if isinstance(e, PermissionError):
        return SBRError(
            f"Dataset file {path} cannot be read: permission denied. Fix its permissions "
            f"(e.g. chmod u+r {path}) or run as its owner."
        )
    return SBRError(f"Dataset file {path} cannot be read ({e}); restore or re-download the dataset.")


def read_json_file(path: Path):
    """A dataset's JSON file, with errors naming it (unreadable, permission, corrupt)."""
    try:
        return json.loads(path.read_text())
    except OSError as e:
        raise _unreadable(path, e) from e
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise SBRError(f"Dataset file {path} is corrupt ({e}); re-download or restore the dataset.") from e


def _read_parquet(path: Path, columns: list[str] | None = None):
    import pyarrow.parquet as pq

    try:
        return pq.read_table(path, columns=columns)
    except OSError as e:
        if isinstance(e, PermissionError) or not os.access(path, os.R_OK):
            raise _unreadable(path, PermissionError(str(e))) from e
        raise SBRError(f"Dataset file {path} is corrupt ({e}); restore or re-download the dataset.") from e
    except Exception as e:  # ArrowInvalid and friends
        raise SBRError(
            f"Dataset file {path} is corrupt ({type(e).__name__}: {e}); restore or re-download the dataset."
        ) from e


def _require(root: Path, path: Path, what: str) -> None:
    if not path.exists():
        raise DatasetFolderError(
            root,
            f"{path} is missing ({what}); the dataset folder {root} is incomplete. Restore the file (or "
            "re-download the dataset).",
        )
    if not os.access(path, os.R_OK):
        raise _unreadable(path, PermissionError())


NUMERIC_DTYPES = ("float16", "float32", "float64", "int8", "int16", "int32", "int64", "uint8", "bool")


def _check_info(info: dict, info_path: Path) -> None:
    """The info.json fields the loader needs, of the right type."""
    for key, kind in (("fps", (int, float)), ("features", dict), ("data_path", str)):
        value = info.get(key)
        if not isinstance(value, kind) or isinstance(value, bool):
            raise SBRError(
                f"{info_path}: {key!r} is {value!r}, not a {'number' if key == 'fps' else kind.__name__}; "
                "fix the file or restore the dataset."
            )


def _check_data_columns(path: Path, table, features: dict, info_path: Path) -> None:
    """Each numeric feature of info.json is a numeric column of ``table`` (read from ``path``) with the
    width info.json says."""
    import pyarrow as pa

    schema = table.schema
    for key, ft in features.items():
        if ft.get("dtype") not in NUMERIC_DTYPES:
            continue
        if key not in schema.names:
            raise SBRError(f"Data file {path} has no column {key!r}, which {info_path} lists as a feature.")
        arrow_type = schema.field(key).type
        base = (
            arrow_type.value_type
            if pa.types.is_list(arrow_type) or pa.types.is_fixed_size_list(arrow_type)
            else arrow_type
        )
        if not (pa.types.is_integer(base) or pa.types.is_floating(base) or pa.types.is_boolean(base)):
            raise SBRError(
                f"Column {key!r} of {path} holds {arrow_type}, but {info_path} says {ft['dtype']}; the data "
                "file does not match its metadata. Restore the dataset or fix the column."
            )
        width = int(np.prod(ft.get("shape") or [1]))
        if pa.types.is_fixed_size_list(arrow_type) and arrow_type.list_size != width:
            raise SBRError(
                f"Column {key!r} of {path} has width {arrow_type.list_size}, but {info_path} says shape "
                f"{ft.get('shape')}. Restore the dataset or fix info.json."
            )


def _check_widths(path: Path, table, features: dict) -> None:
    """The per-row width of each list column agrees with info.json (variable-size lists)."""
    import pyarrow as pa
    import pyarrow.compute as pc

    for key, ft in features.items():
        if key not in table.column_names or ft.get("dtype") not in NUMERIC_DTYPES:
            continue
        column = table.column(key)
        if not pa.types.is_list(column.type) and not pa.types.is_large_list(column.type):
            continue
        width = int(np.prod(ft.get("shape") or [1]))
        lengths = pc.list_value_length(column).to_numpy(zero_copy_only=False)
        if len(lengths) and (lengths != width).any():
            raise SBRError(
                f"Column {key!r} of {path} has rows of width {sorted(set(lengths.tolist()))[:5]}, but "
                f"meta/info.json says shape {ft.get('shape')}. Restore the dataset or fix info.json."
            )


# Files named in the one message about missing or damaged files; the rest are counted.
MAX_LISTED_FILES = 10


@dataclass
class FileProblem:
    """A data or video file that an episode needs and that is missing, unreadable or damaged.

    Attributes:
        path: The file, relative to the dataset folder.
        problem: ``missing``, or what is wrong with it.
        episodes: The episodes whose frames it holds.
    """

    path: Path
    problem: str
    episodes: set[int] = field(default_factory=set)


def check_local_layout(root: Path, exclude: set[int] | None = None) -> set[int]:
    """Checks a local dataset's files before LeRobot opens it, so a missing or damaged file is named
    (LeRobot would fall back to the hub, which offline reads as "offline mode is enabled").

    Checked: meta/info.json (fps, features, data_path), meta/stats.json (JSON, when present),
    meta/tasks.parquet, meta/episodes/*, data/* (columns and widths against info.json), and the data and
    video files each episode of meta/episodes points to. Missing or damaged data and video files are all
    found before one error names them (:func:`missing_files_error`).

    Args:
        root: The dataset folder.
        exclude: Episodes to leave out (the loader's ``exclude_episodes``): their files are not needed.

    Returns:
        The episodes meta/episodes lists.

    Raises:
        SBRError: Naming the missing, unreadable or inconsistent file(s) and the fix
            (:class:`MissingFilesError` for the data and video files of episodes).
    """
    exclude = exclude or set()
    info_path = root / "meta" / "info.json"
    info = read_json_file(info_path)
    _check_info(info, info_path)
    stats_path = root / "meta" / "stats.json"
    if stats_path.exists():
        read_json_file(stats_path)
    _require(root, root / "meta" / "tasks.parquet", "the task list")
    _require(root, root / "meta" / "episodes", "the episode metadata")
    episode_files = sorted((root / "meta" / "episodes").glob("*/*.parquet"))
    if not episode_files:
        raise SBRError(f"{root / 'meta' / 'episodes'} holds no parquet file; restore the episode metadata.")
    _require(root, root / "data", "the frames")
    episodes = [ep for path in episode_files for ep in _read_parquet(path).to_pylist()]
    listed = {int(ep["episode_index"]) for ep in episodes if "episode_index" in ep}
    problems: dict[Path, FileProblem] = {}
    stored = _check_data_files(root, info, info_path, problems)
    _check_episode_files(
        root, [ep for ep in episodes if ep.get("episode_index") not in exclude], info, problems
    )
    if problems:
        raise missing_files_error(root, list(problems.values()), listed - exclude)
    if stored - listed:
        raise SBRError(
            f"{root / 'data'} holds episode(s) {sorted(stored - listed)[:10]} that "
            f"{root / 'meta' / 'episodes'} does not list; the metadata is incomplete. Restore "
            "meta/episodes or re-record the dataset."
        )
    return listed


def _check_data_files(root: Path, info: dict, info_path: Path, problems: dict[Path, FileProblem]) -> set[int]:
    """Reads every data file (LeRobot loads them all, whatever the episodes): columns and widths must match
    info.json; one that does not read is added to ``problems``. Returns the episodes they hold."""
    stored: set[int] = set()
    for path in sorted((root / "data").glob("*/*.parquet")):
        try:
            table = _read_parquet(path)
        except SBRError as e:
            problems[path] = FileProblem(path.relative_to(root), _problem_of(e))
            continue
        _check_data_columns(path, table, info["features"], info_path)
        _check_widths(path, table, info["features"])
        if "episode_index" in table.column_names:
            stored.update(int(e) for e in pa_unique(table.column("episode_index")))
    return stored


def _problem_of(error: SBRError) -> str:
    """The short reason in a file error: ``corrupt (ArrowInvalid)``, ``unreadable (permission denied)``."""
    text = str(error)
    if "permission denied" in text:
        return "unreadable (permission denied)"
    cause = error.__cause__
    return f"corrupt ({type(cause).__name__})" if cause is not None else "corrupt"


def missing_files_error(root: Path, problems: list[FileProblem], listed: set[int]) -> MissingFilesError:
    """One error for all the missing or damaged files: how many, which (the first
    :data:`MAX_LISTED_FILES`), the episodes they hold, and the fix (restore them; the command layer adds how
    to leave those episodes out, where the run can)."""
    problems = sorted(problems, key=lambda p: str(p.path))
    affected = set().union(*(p.episodes for p in problems))
    shown = [f"{p.path} is {p.problem}{_episodes_note(p.episodes)}" for p in problems[:MAX_LISTED_FILES]]
    more = len(problems) - len(shown)
    listing = "; ".join(shown) + (f"; and {more} more" if more else "")
    count = f"{len(problems)} file{'s' * (len(problems) != 1)} of the dataset at {root}"
    episodes = f"episode{'s' * (len(affected) != 1)} {format_ranges(affected)}" if affected else ""
    text = f"{count} {'are' if len(problems) != 1 else 'is'} missing or damaged"
    text += f", holding {episodes} ({len(affected)} of {len(listed)})" if affected else ""
    text += f": {listing}. Restore them (or re-download the dataset)"
    damaged_data = any(p.problem != "missing" and p.path.parts[0] == "data" for p in problems)
    if damaged_data:
        text += "; a damaged data file must be restored or moved out of data/ (then its episodes are missing)"
    return MissingFilesError(root, text + ".", affected, damaged_data)


def _episodes_note(episodes: set[int]) -> str:
    if not episodes:
        return ""
    return f", holding episode{'s' * (len(episodes) != 1)} {format_ranges(episodes)}"


def pa_unique(column) -> list:
    """The distinct values of a pyarrow column."""
    import pyarrow.compute as pc

    return pc.unique(column).to_pylist()


def _check_episode_files(
    root: Path, episodes: list[dict], info: dict, problems: dict[Path, FileProblem]
) -> None:
    """The data file and the video files each episode of meta/episodes names exist and are intact; each one
    that is not is added to ``problems`` with the episodes it holds."""
    videos = [k for k, ft in info["features"].items() if ft.get("dtype") == "video"]
    checked: dict[Path, str | None] = {}
    for ep in episodes:
        index = int(ep["episode_index"]) if ep.get("episode_index") is not None else None
        try:
            data = root / info["data_path"].format(
                chunk_index=ep["data/chunk_index"], file_index=ep["data/file_index"]
            )
        except (KeyError, IndexError, ValueError) as e:
            raise SBRError(f"{root}/meta/episodes lacks {e} for episode {ep.get('episode_index')}.") from e
        files = [data]
        for key in videos:
            chunk, file = ep.get(f"videos/{key}/chunk_index"), ep.get(f"videos/{key}/file_index")
            if chunk is not None and file is not None and info.get("video_path"):
                files.append(
                    root / info["video_path"].format(video_key=key, chunk_index=chunk, file_index=file)
                )
        for path in files:
            if path not in checked:
                checked[path] = _file_problem(path)
            if path in problems or checked[path] is not None:
                problem = problems.setdefault(path, FileProblem(path.relative_to(root), checked[path] or ""))
                if index is not None:
                    problem.episodes.add(index)


def _file_problem(path: Path) -> str | None:
    """What is wrong with a data or video file an episode needs (None: nothing found)."""
    if not path.exists():
        return "missing"
    if not os.access(path, os.R_OK):
        return "unreadable (permission denied)"
    if path.suffix == ".mp4":
        try:
            check_mp4_boxes(path)
        except SBRError:
            return "corrupt (truncated, or no 'moov' box)"
    return None


def check_mp4_boxes(path: Path) -> None:
    """Checks the top-level boxes of an MP4 file: they must tile the file and include ``moov`` (a file cut
    short loses its end, and FFmpeg then only says "moov atom not found").

    Raises:
        SBRError: Naming the file, when it is truncated or has no ``moov`` box.
    """
    size = path.stat().st_size
    types, offset = [], 0
    try:
        with open(path, "rb") as f:
            while offset < size:
                f.seek(offset)
                header = f.read(16)
                if len(header) < 8:
                    break
                box_size, box_type = int.from_bytes(header[:4], "big"), header[4:8]
                if box_size == 1 and len(header) == 16:
                    box_size = int.from_bytes(header[8:16], "big")
                elif box_size == 0:
                    box_size = size - offset
                if box_size < 8 or offset + box_size > size:
                    break
                types.append(box_type)
                offset += box_size
    except OSError as e:
        raise _unreadable(path, e) from e
    if offset != size or b"moov" not in types:
        raise SBRError(
            f"Video file {path} is corrupt (truncated at byte {offset} of {size}, or no 'moov' box), so a "
            "decoder could not decode it. Restore or re-download the dataset (or re-record the affected "
            "episodes)."
        )


def find_corrupt_parquet(root: Path) -> tuple[Path, str] | None:
    """The first parquet file under ``root`` whose footer or row groups cannot be read, with the reason."""
    import pyarrow.parquet as pq

    for path in sorted(root.rglob("*.parquet")):
        try:
            pq.read_table(path)
        except Exception as e:  # pyarrow raises ArrowInvalid, OSError, ... for damaged files
            return path, f"{type(e).__name__}: {e}"
    return None


def listed_episodes(root: Path) -> set[int]:
    """The episodes meta/episodes lists (none when it does not read: :func:`check_local_layout` says why)."""
    try:
        return {
            int(e)
            for path in sorted((root / "meta" / "episodes").glob("*/*.parquet"))
            for e in _read_parquet(path, ["episode_index"]).column("episode_index").to_pylist()
        }
    except (SBRError, KeyError):
        return set()


def check_episode_metadata(dataset, lengths: dict[int, int], starts: dict[int, int]) -> None:
    """Checks that meta/episodes agrees with the stored frames: the same episodes, and for each its
    ``length``, ``dataset_from_index`` and ``dataset_to_index`` (the rows it spans).

    Raises:
        SBRError: Naming the episode, what meta/episodes says and what the data holds.
    """
    where = f"Dataset {dataset.repo_id} at {dataset.root}"
    listed = {int(ep["episode_index"]): ep for ep in dataset.meta.episodes}
    unlisted = sorted(set(lengths) - set(listed))
    if unlisted:
        raise SBRError(
            f"{where}: the data holds episode(s) {unlisted[:10]} that meta/episodes does not list; the "
            "metadata is incomplete. Restore meta/episodes or re-record the dataset."
        )
    for ep in sorted(lengths):
        meta = listed[ep]
        stored = {
            "length": lengths[ep],
            "dataset_from_index": starts[ep],
            "dataset_to_index": starts[ep] + lengths[ep],
        }
        for key, value in stored.items():
            if key in meta and meta[key] is not None and int(meta[key]) != value:
                raise SBRError(
                    f"{where}: meta/episodes says episode {ep} has {key} {int(meta[key])}, but the data "
                    f"holds {value} ({lengths[ep]} frames from row {starts[ep]}). The metadata does not "
                    "match the data; restore the dataset or re-record the episode."
                )


def check_task_indices(dataset, task_index: np.ndarray) -> None:
    """Every frame's ``task_index`` has a task in meta/tasks.parquet."""
    tasks = dataset.meta.tasks
    known = {int(i) for i in tasks["task_index"]} if tasks is not None else set()
    unknown = sorted(set(np.unique(task_index).tolist()) - known)
    if unknown:
        raise SBRError(
            f"Dataset {dataset.repo_id} at {dataset.root}: frames have task_index {unknown[:10]}, which "
            f"meta/tasks.parquet does not list (it has {sorted(known)[:10]}). Restore meta/tasks.parquet "
            "or re-record the dataset."
        )
