"""The dataset I/O layer's errors worded for `retrieve`'s command line.

:mod:`lerobot_sbr.datasets` names its parameters (``root``, ``exclude_episodes``, ``episodes``, ...) and no
flag: its errors are :class:`~lerobot_sbr.errors.ParameterError`\\ s. Here each parameter is mapped to the
dotted key that gave it in this run, and the message names that key in both spellings
(``--dataset.root (--root): ...``), with the fix that needs a flag (the folder to pass instead, the episodes
to leave out).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from contextlib import contextmanager

from lerobot_sbr.episode_ranges import format_ranges
from lerobot_sbr.errors import (
    FeatureMismatchError,
    MissingFilesError,
    OutputExistsError,
    ParameterError,
    SBRError,
)
from lerobot_sbr.retrieve.unused_flags import OLD_FLAGS, flag_names

EXCLUDE_KEY = "dataset.exclude_episodes"
# The dotted key that gives each parameter of the I/O layer's loaders (the source dataset, the expert rule,
# the camera features); an expert dataset's and a prior's folder: expert.root, priors.roots.
MAIN_FLAGS = {"root": "dataset.root", "exclude_episodes": EXCLUDE_KEY}
EXPERT_FLAGS = {"episodes": "expert.episodes", "task": "expert.task", "success_key": "expert.key"}
OUTPUT_FLAGS = {"force": "output.force", "output_root": "output.root"}
CAMERA_FLAGS = {
    "kind": "camera_features.type",
    "cameras": "camera_features.cameras",
    "scratch_size": "camera_features.size",
    "cache_dir": "camera_features.cache_dir",
}
CACHE_FLAGS = {"cache_dir": "camera_features.cache_dir"}


def flag_value(key: str, value: object) -> str:
    """A key given a value, in both spellings: ``--dataset.root=DIR (--root DIR)``."""
    old = OLD_FLAGS.get(key)
    return f"--{key}={value}" + (f" ({old} {value})" if old else "")


def worded(error: ParameterError, keys: Mapping[str, str]) -> SBRError:
    """``error`` with the flag that gave its parameter (``keys``: parameter -> dotted key), and the fixes
    that need a flag; an error of a parameter ``keys`` lacks as it is."""
    key = keys.get(error.parameter)
    if key is None:
        return error
    if isinstance(error, OutputExistsError):
        other = f", or choose another {flag_names(keys['output_root'])}" if "output_root" in keys else ""
        return SBRError(f"{error} Pass {flag_names(key)} to replace it{other}.")
    text = f"{flag_names(key)}: {error}"
    if error.use_instead is not None:
        text += f" Pass {flag_value(key, error.use_instead)} instead."
    if isinstance(error, MissingFilesError) and EXCLUDE_KEY in keys.values() and error.affected:
        if error.damaged_data:
            text += f" Episodes whose files are missing can be left out with {flag_names(EXCLUDE_KEY)}."
        else:
            text += (
                f" Or leave those episodes out with {flag_value(EXCLUDE_KEY, format_ranges(error.affected))}."
            )
    return SBRError(text)


@contextmanager
def flags_for(keys: Mapping[str, str]) -> Iterator[None]:
    """Rewords a :class:`ParameterError` raised inside with :func:`worded` (``keys``: parameter -> dotted
    key)."""
    try:
        yield
    except ParameterError as e:
        if e.parameter not in keys:
            raise
        raise worded(e, keys) from e


def mismatch_worded(error: FeatureMismatchError) -> SBRError:
    """A feature mismatch with the flag of the mapping that fixes it, when one does."""
    if error.mapping is None:
        return error
    key = f"dataset.{error.mapping}"
    return SBRError(f"{error} The mapping: --{key}=[OTHER=MAIN] ({OLD_FLAGS[key]} OTHER=MAIN).")


@contextmanager
def output_flags(force: str, root: str) -> Iterator[None]:
    """Words the staging layer's errors (:mod:`lerobot_sbr.datasets.staging`) raised inside with a
    command's own flags: ``force`` replaces an output, ``root`` chooses the folder (as that command spells
    them, e.g. ``--force`` and ``--out`` for add-sbr-columns)."""
    try:
        yield
    except OutputExistsError as e:
        raise SBRError(f"{e} Pass {force} to replace it, or choose another {root}.") from e
    except ParameterError as e:
        if e.parameter not in ("force", "output_root"):
            raise
        raise e.for_flag(force if e.parameter == "force" else root) from e
