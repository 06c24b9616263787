"""``--config_path`` files of `lerobot-sbr retrieve`: JSON, or YAML for ``.yaml``/``.yml``.

The file is the config tree as a nested mapping (``{"dataset": {"repo_id": ...}, "search": {"delta":
0.9}}``); a flat file of old flag names (``{"repo_id": ..., "delta": 0.9}``) is read too. Each value is
checked against its field's type and relative paths are made relative to the file's folder
(:mod:`lerobot_sbr.command_config.config_file`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from lerobot_sbr.command_config import config_file
from lerobot_sbr.command_config.config_file import ConfigFileKeys
from lerobot_sbr.errors import SBRError
from lerobot_sbr.retrieve.config import RetrieveConfig
from lerobot_sbr.retrieve.legacy import SPELLINGS

# Keys that hold a folder: relative to the file's folder.
PATH_KEYS = ("dataset.root", "expert.root", "priors.roots", "output.root", "camera_features.cache_dir")
# Keys that hold a local file or a hub repo id: resolved like PATH_KEYS only when the file exists.
FILE_OR_REPO_KEYS = ("camera_features.weights",)
RETRIEVE_FILE = ConfigFileKeys(
    RetrieveConfig, "lerobot-sbr retrieve", SPELLINGS, PATH_KEYS, FILE_OR_REPO_KEYS, flag="--config"
)


def read_config_file(path: str | Path) -> dict[str, Any]:
    """The nested, type-checked values of a ``--config_path`` file, with relative paths resolved against
    the file's folder.

    Raises:
        SBRError: The file cannot be read, is not a mapping, has an unknown key or a value of the wrong
            type.
    """
    return config_file.read_config_file(path, RETRIEVE_FILE)


def file_legacy_keys(path: str | Path) -> set[str]:
    """The old flat keys of a ``--config_path`` file that set no key of the tree (``delta_criterion``),
    for :mod:`~lerobot_sbr.retrieve.unused_flags`; nothing for a file that cannot be read (reading it
    again raises the error)."""
    try:
        values = config_file.load(Path(path), "--config")
    except SBRError:
        return set()
    return {"delta_criterion"} & set(values) if isinstance(values, dict) else set()
