"""Where an `inspect` recording goes: a ``.rrd`` file, a local Rerun viewer, or a served web viewer."""

from __future__ import annotations

import logging
import shutil
import sys
import urllib.parse
from pathlib import Path

from lerobot_sbr.errors import SBRError
from lerobot_sbr.inspection.config import SaveViewer, ServeViewer, SpawnViewer, ViewerConfig

logger = logging.getLogger(__name__)


def _bundled_viewer() -> str | None:
    """The ``rerun`` viewer installed beside this Python (a venv's bin/ is often not on PATH)."""
    candidate = Path(sys.executable).parent / "rerun"
    return str(candidate) if candidate.exists() else None


def _port_error(viewer: ServeViewer, error: Exception) -> SBRError:
    return SBRError(
        f"Could not serve the viewer on ports {viewer.port} (web) / {viewer.grpc_port} (gRPC): {error}. "
        "Choose free ones with --port and --grpc-port."
    )


def web_url(viewer: ServeViewer, uri: str) -> str:
    """The web viewer's address, reading the recording from the gRPC server at ``uri``."""
    return f"http://localhost:{viewer.port}/?url={urllib.parse.quote(uri, safe='')}"


def serve_web_viewer(viewer: ServeViewer, uri: str) -> None:
    """Starts the web viewer (its page; the data comes from the gRPC server at ``uri``).

    Raises:
        SBRError: The port is taken.
    """
    import rerun as rr

    logger.info("Web viewer: %s (gRPC %s)", web_url(viewer, uri), uri)
    try:
        rr.serve_web_viewer(web_port=viewer.port, open_browser=False, connect_to=uri)
    except Exception as e:  # the bindings raise RuntimeError/OSError when a port is taken
        raise _port_error(viewer, e) from e


def _save(rec, viewer: SaveViewer, blueprint) -> str:
    path = Path(viewer.path).expanduser().resolve()
    path.parent.mkdir(parents=True, exist_ok=True)
    rec.save(path, default_blueprint=blueprint)
    return f"Saved {path}; open it with `rerun {path}`."


def _serve(rec, viewer: ServeViewer, blueprint) -> tuple[str, str]:
    try:
        # rerun-sdk 0.33 hangs in about a third of serve_grpc(default_blueprint=...) calls; a blueprint
        # sent once the server is up reaches every viewer the same way (the server buffers it).
        uri = rec.serve_grpc(grpc_port=viewer.grpc_port, server_memory_limit=viewer.memory_limit)
    except Exception as e:  # the bindings raise RuntimeError/OSError when a port is taken
        raise _port_error(viewer, e) from e
    rec.send_blueprint(blueprint)
    ports = f"-L {viewer.port}:localhost:{viewer.port} -L {viewer.grpc_port}:localhost:{viewer.grpc_port}"
    return (
        f"Serving the web viewer at {web_url(viewer, uri)} (data over gRPC at {uri}); from another machine, "
        f"tunnel both ports (ssh {ports} HOST). Ctrl-C stops it.",
        uri,
    )


def _spawn(rec, viewer: SpawnViewer, blueprint) -> str:
    import rerun as rr

    try:
        rr.spawn(
            port=viewer.grpc_port,
            memory_limit=viewer.memory_limit,
            executable_path=shutil.which("rerun") or _bundled_viewer(),
            default_blueprint=blueprint,
            recording=rec,
        )
    except Exception as e:
        raise SBRError(
            f"Could not start a local Rerun viewer ({type(e).__name__}: {e}). On a machine without a display "
            "use --save FILE.rrd (and open it with `rerun FILE.rrd`) or --serve (a web viewer)."
        ) from e
    return "Streamed to a local Rerun viewer."


def open_sink(rec, viewer: ViewerConfig, blueprint) -> tuple[str, str | None]:
    """Connects the recording to the chosen viewer; returns a line for the summary and, when serving, the
    gRPC URI the web viewer is to connect to (:func:`serve_web_viewer` starts it).

    Raises:
        SBRError: The viewer cannot start (a port taken, no display).
    """
    if isinstance(viewer, SaveViewer):
        return _save(rec, viewer, blueprint), None
    if isinstance(viewer, ServeViewer):
        return _serve(rec, viewer, blueprint)
    return _spawn(rec, viewer, blueprint), None
