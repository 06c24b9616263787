"""An on-disk cache of per-frame camera features, safe against runs killed mid-write."""

from __future__ import annotations

import hashlib
import json
import logging
import os
from pathlib import Path

import numpy as np

from lerobot_sbr.errors import ParameterError

logger = logging.getLogger(__name__)

CACHE_VERSION = 1


def default_cache_dir() -> Path:
    """``$HF_LEROBOT_HOME/.sbr_cache/features`` (``~/.cache/huggingface/lerobot/...`` by default)."""
    from lerobot.utils.constants import HF_LEROBOT_HOME

    return Path(HF_LEROBOT_HOME) / ".sbr_cache" / "features"


def cache_key(fields: dict) -> str:
    """A stable hash of the fields that identify one cache entry."""
    blob = json.dumps({"version": CACHE_VERSION, **fields}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:32]


def _array_digest(array: np.ndarray) -> str:
    # Not hashlib.file_digest: the checksum is of the array in memory, the bytes just loaded or saved.
    return hashlib.sha256(np.ascontiguousarray(array).tobytes()).hexdigest()


class FeatureCache:
    """Arrays stored as ``<key>.npy`` with a ``<key>.json`` sidecar holding the key fields and a checksum;
    ``<key>`` is :func:`cache_key` of the fields that identify the entry.

    The array is written to a temporary file and renamed into place before the sidecar is, so an entry is
    only visible once complete; an entry whose checksum, shape or dtype does not match is treated as a miss
    (and rewritten by the caller).

    Args:
        root: Cache folder.
    """

    def __init__(self, root: str | Path):
        self.root = Path(root)
        if self.root.exists() and not self.root.is_dir():
            raise ParameterError(
                "cache_dir",
                f"the feature cache folder {self.root} is a file; pass a folder, or leave it out to use the "
                "default.",
            )
        self.remove_orphans()

    def remove_orphans(self) -> None:
        """Removes the ``*.tmp-<pid>`` files of saves whose process is gone (killed mid-write)."""
        from lerobot_sbr.datasets.staging import process_alive

        if not self.root.is_dir():
            return
        for path in self.root.glob("*.tmp-*"):
            pid = path.name.rsplit(".tmp-", 1)[-1]
            if pid.isdigit() and int(pid) != os.getpid() and not process_alive(int(pid)):
                logger.info("Removing %s, left by a run killed while writing the feature cache.", path)
                path.unlink(missing_ok=True)

    def _paths(self, key: str) -> tuple[Path, Path]:
        return self.root / f"{key}.npy", self.root / f"{key}.json"

    def has(self, fields: dict) -> bool:
        """Whether an entry is stored under ``fields`` (:meth:`load` still checks it is intact)."""
        return all(path.exists() for path in self._paths(cache_key(fields)))

    def remove(self, fields: dict) -> None:
        """Deletes the entry stored under ``fields``, if any (the sidecar first, so no reader sees a
        sidecar without its array)."""
        data_path, meta_path = self._paths(cache_key(fields))
        meta_path.unlink(missing_ok=True)
        data_path.unlink(missing_ok=True)

    def load(self, fields: dict) -> np.ndarray | None:
        """Returns the array cached under ``fields``, or None when missing or corrupt."""
        data_path, meta_path = self._paths(cache_key(fields))
        if not meta_path.exists() or not data_path.exists():
            return None
        try:
            meta = json.loads(meta_path.read_text())
            array = np.load(data_path, allow_pickle=False)
        except (OSError, ValueError, json.JSONDecodeError) as e:
            logger.warning("Feature cache entry %s is unreadable (%s); recomputing it.", data_path, e)
            return None
        if (
            list(array.shape) != meta.get("shape")
            or str(array.dtype) != meta.get("dtype")
            or _array_digest(array) != meta.get("sha256")
        ):
            logger.warning(
                "Feature cache entry %s is corrupt (checksum/shape mismatch); recomputing it.", data_path
            )
            return None
        return array

    def save(self, fields: dict, array: np.ndarray) -> Path:
        """Writes ``array`` atomically under ``fields``; returns the data path."""
        try:
            self.root.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise ParameterError(
                "cache_dir",
                f"Cannot create the feature cache folder {self.root} ({os.strerror(e.errno or 0) or e}); "
                "pass a writable folder.",
            ) from e
        data_path, meta_path = self._paths(cache_key(fields))
        suffix = f".tmp-{os.getpid()}"
        tmp_data = data_path.with_name(data_path.name + suffix)
        tmp_meta = meta_path.with_name(meta_path.name + suffix)
        meta = {
            "fields": fields,
            "shape": list(array.shape),
            "dtype": str(array.dtype),
            "sha256": _array_digest(array),
        }
        try:
            with open(tmp_data, "wb") as f:
                np.save(f, array, allow_pickle=False)
                f.flush()
                os.fsync(f.fileno())
            tmp_meta.write_text(json.dumps(meta, indent=1, default=str))
            os.replace(tmp_data, data_path)
            os.replace(tmp_meta, meta_path)
        except BaseException as e:
            tmp_data.unlink(missing_ok=True)
            tmp_meta.unlink(missing_ok=True)
            if isinstance(e, OSError):
                raise ParameterError(
                    "cache_dir",
                    f"Cannot write the feature cache entry {data_path} ({e}); pass a writable folder with "
                    "free space.",
                ) from e
            raise
        return data_path
