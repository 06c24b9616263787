"""LeRobotDataset format versions: lerobot-sbr reads v3.0; a v2.1 dataset is stopped with the exact command
that converts a copy of it with LeRobot's own converter (the source is never modified). The errors are
:class:`DatasetFolderError` with the converted copy as ``use_instead``; the command layer says how to
pass it."""

from __future__ import annotations

import json
import shlex
from pathlib import Path

from lerobot_sbr.errors import DatasetFolderError

CONVERTER = "python -m lerobot.scripts.convert_dataset_v21_to_v30"
CONVERTIBLE = "v2.1"


def converted_root(root: Path) -> Path:
    """Where the converted copy of the v2.1 dataset at ``root`` goes: ``<root>_v3.0`` beside it."""
    return root.parent / f"{root.name}_v3.0"


def conversion_command(repo_id: str, root: Path) -> str:
    """The shell command that copies the v2.1 dataset at ``root`` to :func:`converted_root` and converts the
    copy to v3.0 with LeRobot's converter, offline (``--root`` given, ``--push-to-hub=false``). The converter
    works in place on the copy and leaves the v2.1 copy beside it as ``<copy>_old``."""
    target = converted_root(root)
    return (
        f"cp -r {shlex.quote(str(root))} {shlex.quote(str(target))} && {CONVERTER} "
        f"--repo-id={shlex.quote(repo_id)} --root={shlex.quote(str(target))} --push-to-hub=false"
    )


def old_format_error(root: Path, version: str, repo_id: str | None) -> DatasetFolderError:
    """The error for a local dataset of format ``version`` (not v3): for v2.1 the command that converts a copy
    (the copy is ``use_instead``, also when it exists already), for older formats what to do."""
    if version != CONVERTIBLE:
        return DatasetFolderError(
            root,
            f"{root} is a LeRobotDataset {version}; lerobot-sbr reads format v3.0 only, and LeRobot converts "
            f"only v2.1 to v3.0 ({CONVERTER}). Convert it to v2.1 with an older LeRobot release first.",
        )
    target = converted_root(root)
    if _version_of(target) == "v3.0":
        return DatasetFolderError(
            root, f"{root} is a LeRobotDataset v2.1, and {target} holds a v3.0 copy of it.", target
        )
    repo = repo_id or f"local/{root.name}"
    return DatasetFolderError(
        root,
        f"{root} is a LeRobotDataset v2.1; lerobot-sbr reads format v3.0. Convert a copy of it with "
        f"LeRobot's converter, offline (the source stays as it is): `{conversion_command(repo, root)}` "
        f"(the v2.1 copy the converter leaves at {target}_old can be deleted).",
        target,
    )


def hub_old_format_error(repo_id: str) -> DatasetFolderError:
    """The error for a hub dataset of format v2.1: the command that downloads and converts it into a local
    folder (the hub repo is not touched), which is ``use_instead``."""
    from lerobot.utils.constants import HF_LEROBOT_HOME

    target = Path(HF_LEROBOT_HOME) / f"{repo_id}_v3.0"
    return DatasetFolderError(
        None,
        f"The hub dataset {repo_id} is a LeRobotDataset v2.1; lerobot-sbr reads format v3.0. Download and "
        f"convert it into a local folder with LeRobot's converter (the hub repo is not changed): "
        f"`{CONVERTER} --repo-id={shlex.quote(repo_id)} --root={shlex.quote(str(target))} "
        "--push-to-hub=false`.",
        target,
    )


def _version_of(root: Path) -> str | None:
    """The ``codebase_version`` in ``root/meta/info.json``, or None when there is none to read."""
    try:
        return str(json.loads((root / "meta" / "info.json").read_text())["codebase_version"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
