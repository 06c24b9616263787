"""The spellings `lerobot-sbr inspect` had before its draccus config tree, kept so that existing command
lines (``lerobot-sbr inspect OUTPUT --episodes 0-5,9 --save tea.rrd``) run as they are: the output as the
first argument, ``--save``/``--spawn``/``--serve`` choosing the viewer, ``--port``, ``--grpc-port``,
``--latent-map``, ``--jpeg-quality``, ``--source-root``, ``--expert-root``, ``--prior-root``.
"""

from __future__ import annotations

from typing import Any

from lerobot_sbr.command_config.spellings import Alias, Spellings


def _viewer(kind: str, path: str | None = None) -> Alias:
    return Alias(path, "value" if path else "switch", sets={"viewer.type": kind})


ALIASES: dict[str, Alias] = {
    "root": Alias("dataset.root"),
    "source_root": Alias("dataset.source_root"),
    "expert_root": Alias("dataset.expert_root"),
    "prior_root": Alias("dataset.prior_roots", "list"),
    "episodes": Alias("episodes.select"),
    "save": _viewer("save", "viewer.path"),
    "spawn": _viewer("spawn"),
    "serve": _viewer("serve"),
    "port": Alias("viewer.port"),
    "grpc_port": Alias("viewer.grpc_port"),
    "latent_map": Alias("latent_map"),
    "jpeg_quality": Alias("camera.jpeg_quality"),
}
# The ports each viewer takes: the old flags gave both to every viewer and the unused one did nothing.
VIEWER_PORTS = {"save": (), "spawn": ("viewer.grpc_port",), "serve": ("viewer.port", "viewer.grpc_port")}


def _complete(keys: dict[str, Any]) -> None:
    """Drops the old port flags the chosen viewer does not take (they were accepted and unused)."""
    kind = keys.get("viewer.type")
    if kind is None:
        return
    for key in ("viewer.port", "viewer.grpc_port"):
        if key not in VIEWER_PORTS[kind]:
            keys.pop(key, None)


SPELLINGS = Spellings(
    aliases=ALIASES,
    exclusive={"viewer.type": "Choose one of --save FILE.rrd, --spawn and --serve (or --viewer.type)."},
    complete=_complete,
    positional="dataset.path",
)
