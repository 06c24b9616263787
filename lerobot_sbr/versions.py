"""Installed versions of the packages a run depends on, for reports (package metadata, no imports)."""

from __future__ import annotations

import platform
from importlib.metadata import PackageNotFoundError, version

CORE_PACKAGES = ("lerobot_policy_sbr", "lerobot", "torch", "numpy")


def package_versions(packages: tuple[str, ...] = CORE_PACKAGES) -> dict[str, str]:
    """Version of each distribution (``"not installed"`` when absent), plus ``python``.

    Args:
        packages: Distribution names, as ``pip`` knows them.
    """
    out = {}
    for name in packages:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "not installed"
    out["python"] = platform.python_version()
    return out
