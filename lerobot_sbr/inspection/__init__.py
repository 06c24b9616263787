"""Looking at what `lerobot-sbr retrieve` kept and why: a Rerun recording and static report figures.

- :func:`run_inspect` (``lerobot-sbr inspect``): reads a retrieval output (``sbr_report.json``,
  ``sbr_frames.npz``) and the source dataset it points back at, and logs camera frames, proprio, actions,
  F per retrieval step, segments and a 2-D latent map to Rerun (``.rrd`` file, local viewer or web viewer).
- :func:`write_report_figures`: the PNG figures `retrieve` writes beside its report.

Nothing here recomputes the retrieval or loads a model. The submodules that need Rerun or matplotlib import
them when called, so importing this package stays cheap (the CLI imports it to build its parser).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from lerobot_sbr.inspection.config import InspectConfig
    from lerobot_sbr.inspection.figures import write_report_figures
    from lerobot_sbr.inspection.recording import run_inspect

__all__ = ["InspectConfig", "run_inspect", "write_report_figures"]

_LAZY = {
    "InspectConfig": "lerobot_sbr.inspection.config",
    "run_inspect": "lerobot_sbr.inspection.recording",
    "write_report_figures": "lerobot_sbr.inspection.figures",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
