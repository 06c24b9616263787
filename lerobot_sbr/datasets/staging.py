"""Staged outputs: written into a hidden folder next to the target, then moved into place in one rename.

Next to an output ``<parent>/<name>`` a run uses ``.<name>.partial-<pid>`` (what it is writing) and, when it
replaces one (``force``), ``.<name>.old-<pid>`` (the output it replaces, for the instant between the two
renames). A run killed by SIGKILL leaves them behind; :func:`recover_leftovers` (run before each new run)
removes staging folders whose process is gone and restores a stranded old output when nothing took its
place.

The guarantees: the target is either absent, the old output or the new complete one; nothing is overwritten
without ``force``, also when another run finished first (checked again at the move); and the log names the
final path, not the staging folder.
"""

from __future__ import annotations

import errno
import logging
import os
import re
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from lerobot_sbr.errors import OutputExistsError, ParameterError, SBRError

logger = logging.getLogger(__name__)

PARTIAL, OLD = "partial", "old"


def staging_dir(output_root: Path, kind: str = PARTIAL, pid: int | None = None) -> Path:
    """The hidden sibling ``.<name>.<kind>-<pid>`` of ``output_root`` (this process by default)."""
    output_root = Path(output_root)
    return output_root.parent / f".{output_root.name}.{kind}-{os.getpid() if pid is None else pid}"


def process_alive(pid: int) -> bool:
    """Whether a process with this id runs (one of another user counts as running)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _remove(path: Path) -> None:
    """Removes a file, link or folder tree."""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink(missing_ok=True)


def _stale(output_root: Path, kind: str) -> list[Path]:
    """The ``kind`` siblings of ``output_root`` whose process is gone."""
    pattern = re.compile(rf"\.{re.escape(output_root.name)}\.{kind}-([0-9]+)")
    if not output_root.parent.is_dir():
        return []
    found = []
    for path in sorted(output_root.parent.iterdir()):
        match = pattern.fullmatch(path.name)
        if match and int(match.group(1)) != os.getpid() and not process_alive(int(match.group(1))):
            found.append(path)
    return found


def recover_leftovers(output_root: Path) -> None:
    """Cleans up after runs on ``output_root`` that were killed: removes their staging folders and restores
    an old output they had moved aside when no new output took its place (else finishes the replacement
    they were asked for by removing it). Everything done is logged with its path."""
    output_root = Path(output_root)
    for path in _stale(output_root, PARTIAL):
        logger.info("Removing %s, the unfinished output of a run that was killed.", path)
        _remove(path)
    for path in _stale(output_root, OLD):
        if not output_root.exists() and not output_root.is_symlink():
            os.replace(path, output_root)
            logger.warning(
                "Restored %s from %s: a run killed while replacing it had moved it aside.",
                output_root,
                path,
            )
        else:
            logger.info("Removing %s, the output a killed run had already replaced.", path)
            try:
                _remove(path)
            except OSError as e:
                logger.warning(
                    "Cannot remove %s, an output a later run replaced: %s. Delete it yourself "
                    "(chmod -R u+w %s && rm -r %s).",
                    path,
                    os.strerror(e.errno) if e.errno else e,
                    path,
                    path,
                )


def _refuse_existing(output_root: Path, force: bool, now: bool = False) -> None:
    if (output_root.exists() or output_root.is_symlink()) and not force:
        when = " (another run wrote it while this one was working)" if now else ""
        raise OutputExistsError(output_root, f"Output folder {output_root} already exists{when}.")
    if force:
        _refuse_undeletable(output_root)


def undeletable_folder(root: Path) -> Path | None:
    """The first folder in the tree at ``root`` whose entries cannot be listed or deleted (no read, write
    or search permission), or None when :func:`_remove` can delete the whole tree. Links are not
    followed: deleting one deletes the link only."""
    root = Path(root)
    if root.is_symlink() or not root.is_dir():
        return None
    for folder, _, _ in os.walk(root, onerror=_raise):
        if not os.access(folder, os.R_OK | os.W_OK | os.X_OK):
            return Path(folder)
    return None


def _raise(error: OSError) -> None:
    raise error


def _refuse_undeletable(output_root: Path) -> None:
    """Refuses to replace (``force``) an output whose files this process cannot delete (a read-only
    folder)."""
    try:
        folder = undeletable_folder(output_root)
        why = "is read-only: its files cannot be deleted"
    except OSError as e:
        folder = Path(e.filename or output_root)
        why = f"cannot be listed ({os.strerror(e.errno) if e.errno else e}), so it is read-only to this run"
    if folder is not None:
        raise ParameterError(
            "force",
            f"cannot replace the output folder {output_root}: {folder} {why}. Make it writable "
            f"(chmod -R u+w {output_root}) or choose another output folder.",
        )


def check_output_location(output_root: Path, force: bool) -> list[Path]:
    """Checks, before any work, that the output can be created: it is new (or ``force``), and a staging
    folder can be made next to it (created and removed here).

    Returns:
        The parent folders this created (removed again by :func:`staged_output` when the run fails).

    Raises:
        OutputExistsError: The output exists without ``force``.
        ParameterError: For ``force``: the output cannot be deleted; for ``output_root``: its folder cannot
            be created (no permission, a read-only or virtual file system, a name too long, a file in the
            way). The command layer words both with its flags.
    """
    output_root = Path(output_root)
    stage = staging_dir(output_root)
    missing: list[Path] = []
    try:
        _refuse_existing(output_root, force)
        missing = [p for p in [output_root.parent, *output_root.parent.parents] if not p.exists()]
        output_root.parent.mkdir(parents=True, exist_ok=True)
        stage.mkdir()
        stage.rmdir()
    except OSError as e:
        for folder in missing:
            _try_rmdir(folder)
        reason = os.strerror(e.errno) if e.errno else str(e)
        if e.errno == errno.ENAMETOOLONG:
            reason += f" (the longest allowed name is {_name_max(output_root)} bytes)"
        raise ParameterError(
            "output_root",
            f"Cannot create the output folder {output_root}: {reason}. Choose one in a writable folder.",
        ) from e
    return missing


def _name_max(path: Path) -> int:
    for folder in [path, *path.parents]:
        try:
            return os.pathconf(folder, "PC_NAME_MAX")
        except OSError:
            continue
    return 255


def _try_rmdir(folder: Path) -> None:
    try:
        folder.rmdir()
    except OSError:
        pass


class _StagePathFilter(logging.Filter):
    """Rewrites the staging folder's path to the final one in log records."""

    def __init__(self, stage: Path, final: Path):
        super().__init__()
        self.stage, self.final = str(stage), str(final)

    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        if self.stage in message:
            record.msg, record.args = message.replace(self.stage, self.final), None
        return True


@contextmanager
def _log_final_paths(stage: Path, final: Path) -> Iterator[None]:
    handlers = logging.getLogger().handlers
    log_filter = _StagePathFilter(stage, final)
    for handler in handlers:
        handler.addFilter(log_filter)
    try:
        yield
    finally:
        for handler in handlers:
            handler.removeFilter(log_filter)


@contextmanager
def staged_output(output_root: Path, force: bool, created: list[Path] | None = None) -> Iterator[Path]:
    """Yields a fresh staging folder path (not created); when the block succeeds, moves it to
    ``output_root``, replacing an existing output only with ``force``.

    On any exception (KeyboardInterrupt and SIGTERM included) the staging folder and the ``created`` parent
    folders are removed and ``output_root`` is left as it was.

    Raises:
        OutputExistsError: ``output_root`` exists without ``force`` (checked again at the move).
    """
    output_root = Path(output_root)
    recover_leftovers(output_root)
    _refuse_existing(output_root, force)
    output_root.parent.mkdir(parents=True, exist_ok=True)
    stage = staging_dir(output_root)
    if stage.exists():
        _remove(stage)
    try:
        with _log_final_paths(stage, output_root):
            yield stage
        _move_into_place(stage, output_root, force)
    except BaseException:
        if stage.exists():
            _remove(stage)
        for folder in created or []:
            _try_rmdir(folder)
        raise


def _move_into_place(stage: Path, output_root: Path, force: bool) -> None:
    """Renames ``stage`` to ``output_root``; an existing output is moved aside first (``force``) and
    removed after, or restored when the rename fails."""
    _refuse_existing(output_root, force, now=True)
    if not force:
        try:
            os.rename(stage, output_root)  # fails on a non-empty folder or a file: no silent replacement
        except OSError as e:
            if e.errno in (errno.EEXIST, errno.ENOTEMPTY, errno.ENOTDIR, errno.EISDIR):
                _refuse_existing(output_root, False, now=True)
            raise
        return
    old = staging_dir(output_root, OLD)
    moved_aside = output_root.exists() or output_root.is_symlink()
    if moved_aside:
        os.replace(output_root, old)
    try:
        os.replace(stage, output_root)
    except BaseException:
        if moved_aside:
            os.replace(old, output_root)
        raise
    if moved_aside:
        _remove_replaced(old, output_root)


def _remove_replaced(old: Path, output_root: Path) -> None:
    """Removes the output that the new one replaced (``force``); when it cannot (its permissions changed since
    :func:`check_output_location`), keeps what is left of it visible as ``<name>.replaced-<pid>`` beside
    the new output and says where."""
    try:
        _remove(old)
    except OSError as e:
        kept = output_root.parent / f"{output_root.name}.replaced-{os.getpid()}"
        try:
            os.replace(old, kept)
        except OSError:
            kept = old
        raise SBRError(
            f"Wrote the new output to {output_root}, but could not delete the one it replaces: "
            f"{os.strerror(e.errno) if e.errno else e}. What is left of it is at {kept}; "
            f"delete it yourself (chmod -R u+w {kept} && rm -r {kept})."
        ) from e
