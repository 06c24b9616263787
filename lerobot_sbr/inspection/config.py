"""The config tree of `lerobot-sbr inspect`, parsed by draccus as `retrieve`'s is.

Groups: the output to inspect and where its datasets are (``--dataset.*``), which episodes to log
(``--episodes.*``), how camera frames are logged (``--camera.*``), and where the recording goes (a choice,
``--viewer.type``: spawn | save | serve). The comment above a field is its ``--help`` text; each group checks
its own fields (``validate``). The defaults open fast on big datasets: the experts, the episodes something
was retrieved from and a few others, frames downscaled.
"""

from __future__ import annotations

import abc
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import draccus

from lerobot_sbr.errors import SBRError

MIN_FRAME_SIZE = 16
PORT_MAX = 65535


@dataclass
class InspectDatasetConfig:
    """The retrieval output to inspect, and where the datasets it read are if they moved."""

    # The retrieval output: the folder `retrieve` wrote, or its repo id (with --dataset.root, or in the
    # LeRobot cache). Also the first argument: `lerobot-sbr inspect OUTPUT`.
    path: str = ""
    # Folder of the output when `path` is a repo id.
    root: str | None = None
    # The source dataset's folder, if it moved since the retrieval.
    source_root: str | None = None
    # The separate expert dataset's folder, if it moved.
    expert_root: str | None = None
    # Where priors (p1, p2... as the report names them) are now, if they moved: NAME=FOLDER pairs, e.g.
    # [p1=/data/play].
    prior_roots: list[str] | None = None

    def validate(self) -> None:
        if not self.path:
            raise SBRError(
                "Name the retrieval output to inspect: lerobot-sbr inspect OUTPUT_FOLDER (or "
                "--dataset.path=OUTPUT, a folder or a repo id)."
            )


@dataclass
class EpisodesConfig:
    """Which episodes get camera frames, series and text (the latent map always shows every frame)."""

    # Episodes to log, e.g. '0-5,9', or 'all'. Numbered as in the source dataset (the report maps them to
    # output episodes); on an edited output (no sbr_report.json) as in the output itself. 'e0-2' names
    # episodes of a separate expert dataset, 'p1:0-3' of a prior. Default: every expert episode, every
    # episode something was retrieved from, and `sample` of the others.
    select: str | None = None
    # Without `select`: how many of the other episodes (neither expert nor retrieved from) to log, drawn at
    # random with `seed`.
    sample: int = 5
    # Seed of that draw.
    seed: int = 0

    def validate(self) -> None:
        if self.sample < 0:
            raise SBRError(
                f"--episodes.sample must be 0 or more, got {self.sample}; for every episode pass "
                "--episodes all."
            )


@dataclass
class CameraConfig:
    """How camera frames are logged."""

    # Longest side, in pixels, of the logged camera frames (downscaled with their aspect ratio, never
    # enlarged); null logs them at full size.
    max_size: int | None = 256
    # JPEG quality of the logged camera frames (1-100).
    jpeg_quality: int = 85

    def validate(self) -> None:
        if self.max_size is not None and self.max_size < MIN_FRAME_SIZE:
            raise SBRError(
                f"--camera.max_size must be at least {MIN_FRAME_SIZE} pixels, got {self.max_size}; "
                "--camera.max_size=null logs full-size frames."
            )
        if not 1 <= self.jpeg_quality <= 100:
            raise SBRError(
                f"--camera.jpeg_quality (--jpeg-quality) must be in 1-100, got {self.jpeg_quality}."
            )


def _check_port(name: str, port: int) -> None:
    if not 1 <= port <= PORT_MAX:
        raise SBRError(f"{name} must be a TCP port (1-{PORT_MAX}), got {port}.")


@dataclass
class ViewerConfig(draccus.ChoiceRegistry, abc.ABC):
    """Where the recording goes (``--viewer.type``)."""

    @property
    def type(self) -> str:
        return type(self).get_choice_name(type(self))

    def validate(self) -> None:  # noqa: B027 (a sink may have nothing to check)
        """Raises :class:`SBRError` for an unusable setting."""


@ViewerConfig.register_subclass("spawn")
@dataclass
class SpawnViewer(ViewerConfig):
    """Stream to a local Rerun viewer, started if needed (--spawn, the default)."""

    # Port of the local viewer (--grpc-port).
    grpc_port: int = 9876
    # How much memory the viewer may use before it drops the oldest data.
    memory_limit: str = "75%"

    def validate(self) -> None:
        _check_port("--viewer.grpc_port (--grpc-port)", self.grpc_port)


@ViewerConfig.register_subclass("save")
@dataclass
class SaveViewer(ViewerConfig):
    """Write the recording to a file (--save FILE.rrd); open it with `rerun FILE.rrd`."""

    # The .rrd file to write.
    path: str = ""

    def validate(self) -> None:
        """Refuses a path that cannot become a recording file, before anything is loaded."""
        path = Path(self.path).expanduser()
        if not self.path:
            raise SBRError("--viewer.path (--save) needs a file name, e.g. --save inspect.rrd.")
        if path.is_dir():
            raise SBRError(f"--save {path} is a folder; give a file name, e.g. {path / 'inspect.rrd'}.")
        if path.suffix != ".rrd":
            raise SBRError(f"--save takes a .rrd file name, got {self.path}.")
        folder = path.parent if str(path.parent) else Path(".")
        if not folder.is_dir():
            raise SBRError(
                f"--save {path}: the folder {folder} does not exist; create it or choose another path."
            )
        if not os.access(folder, os.W_OK | os.X_OK):
            raise SBRError(f"--save {path}: the folder {folder} is not writable; choose another path.")


@ViewerConfig.register_subclass("serve")
@dataclass
class ServeViewer(ViewerConfig):
    """Serve a web viewer, for a remote machine (--serve); Ctrl-C stops it."""

    # Web viewer port (--port).
    port: int = 9090
    # Port of the data server the web viewer reads from (--grpc-port).
    grpc_port: int = 9876
    # How much the data server buffers for viewers that connect late.
    memory_limit: str = "50%"

    def validate(self) -> None:
        _check_port("--viewer.port (--port)", self.port)
        _check_port("--viewer.grpc_port (--grpc-port)", self.grpc_port)
        if self.port == self.grpc_port:
            raise SBRError(f"--port and --grpc-port must differ (both are {self.port}).")


@dataclass
class InspectConfig:
    """Everything `lerobot-sbr inspect` takes (``lerobot-sbr inspect --help``)."""

    dataset: InspectDatasetConfig = field(default_factory=InspectDatasetConfig)
    episodes: EpisodesConfig = field(default_factory=EpisodesConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    viewer: ViewerConfig = field(default_factory=SpawnViewer)
    # 2-D map of the latents: pca, or tsne (numpy; exact t-SNE of up to 1500 sampled frames, the others
    # placed by their nearest sampled neighbours).
    latent_map: Literal["pca", "tsne"] = "pca"

    def validate(self) -> None:
        """Raises :class:`SBRError` for a missing output or an out-of-range option."""
        self.dataset.validate()
        self.episodes.validate()
        self.camera.validate()
        self.viewer.validate()
