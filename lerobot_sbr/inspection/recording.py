"""`lerobot-sbr inspect`: a Rerun recording of what a retrieval kept and why.

Every source episode gets its own pair of timelines, ``<episode>/frame`` (frame index) and ``<episode>/time``
(the dataset's timestamps); switching timeline in the viewer switches episode, and every view follows. The
entities, shared by all episodes:

- ``camera/<name>``: each camera frame, JPEG-compressed (``EncodedImage``).
- ``robot/state``, ``robot/environment_state``, ``robot/action``: time series, one line per dimension.
- ``sbr/similarity/step_<k>``: F of each frame at retrieval step k (imperfect episodes), and
  ``sbr/similarity/threshold`` the δ line.
- ``sbr/weight`` (every frame) and ``sbr/step`` (retrieved frames only): the frame's weight and step.
- ``sbr/lanes/frames``: each frame's class as a coloured lane (expert, retrieved at step k, context,
  reached, rejected); ``sbr/lanes/segments``: the retrieved segments as labelled ranges, coloured by the
  first retrieval step inside them (a state-timeline view).
- ``latent_map/{expert,retrieved,reached,rejected}``: every frame's latent as a 2-D point (static, all
  episodes), ``latent_map/current`` the current frame, ``latent_map/episode`` the current episode's path.
- ``episode/info`` (per episode) and ``report`` (static): text.

Nothing is recomputed and no model is loaded: labels come from ``sbr_frames.npz``, frames, states and
actions from the source dataset the report names.

The parts: :mod:`.episodes` (which episodes, their timelines), :mod:`.layout` (the blueprint),
:mod:`.recording_text` (the Markdown), :mod:`.recording_logger` (what is logged where) and
:mod:`.viewer_sinks` (file, local or web viewer).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

from lerobot_sbr.constants import REPORT_NAME
from lerobot_sbr.datasets.retrieval_output import MAIN_SOURCE
from lerobot_sbr.datasets.source_matching import parse_name_map
from lerobot_sbr.inspection.config import InspectConfig, ServeViewer
from lerobot_sbr.inspection.episodes import EpisodeSelection, EpisodeView, episode_views, select_episodes
from lerobot_sbr.inspection.latent_map import LatentMap, latent_map
from lerobot_sbr.inspection.layout import camera_name, make_blueprint
from lerobot_sbr.inspection.output import (
    RetrievalOutput,
    criterion_names,
    episode_names,
    has_sbr_columns,
    load_columns_output,
    load_retrieval_output,
    load_source_datasets,
    resolve_output_root,
)
from lerobot_sbr.inspection.recording_logger import RecordingLogger, output_cameras
from lerobot_sbr.inspection.viewer_sinks import open_sink, serve_web_viewer, web_url

logger = logging.getLogger(__name__)

APPLICATION_ID = "lerobot_sbr_inspect"


@dataclass
class InspectResult:
    """What `inspect` logged, and (for ``--serve``) the running servers."""

    output_root: Path
    episodes: list[EpisodeView]
    frames: int
    images: int
    sink: str
    seconds: float
    url: str | None = None
    recording: object = field(default=None, repr=False)
    from_columns: bool = False
    selection: EpisodeSelection | None = None
    # Camera key -> ((height, width) decoded, (height, width) logged), for each camera logged.
    frame_sizes: dict[str, tuple[tuple[int, int], tuple[int, int]]] = field(default_factory=dict)

    def numbering_line(self) -> str:
        """Which episode numbers ``--episodes`` and the timelines use: the output's on an edited output
        (read from its ``sbr.*`` columns), the source datasets' otherwise."""
        if self.from_columns:
            return (
                "Episode numbers (--episodes, timelines out_ep*): the output dataset's own, as this edited "
                "output has no sbr_report.json; sbr.source_episode gives each frame's source episode."
            )
        return (
            "Episode numbers (--episodes, timelines ep*): the source dataset's, not the output's; "
            f"{REPORT_NAME} maps them (expert_output_episodes, segments[].output_episode)."
        )

    def left_out_lines(self) -> list[str]:
        """What the defaults left out (episodes beyond the sample, full-size frames) and the flag that
        brings each back."""
        lines = []
        sel = self.selection
        if sel is not None and sel.left_out:
            lines.append(
                f"Left out {sel.left_out} episode(s) ({sel.left_out_frames} frames) that are neither expert "
                f"nor retrieved from, beyond a sample of {sel.sample}: --episodes all logs every episode, "
                "--episodes.sample N logs N of them, --episodes 0-5,9 names them (the latent map shows "
                "every frame either way)."
            )
        scaled = {k: sizes for k, sizes in self.frame_sizes.items() if sizes[0] != sizes[1]}
        if scaled:
            sizes = ", ".join(
                f"{camera_name(k)} {a[1]}x{a[0]} -> {b[1]}x{b[0]}" for k, (a, b) in scaled.items()
            )
            lines.append(
                f"Camera frames downscaled ({sizes}): --camera.max_size=null logs them at full size."
            )
        return lines

    def lines(self) -> list[str]:
        """A human-readable summary."""
        return [
            f"Logged {len(self.episodes)} episode(s), {self.frames} frames and {self.images} camera images "
            f"of the retrieval in {self.output_root} in {self.seconds:.1f} s.",
            f"Timelines: {', '.join(e.timeline for e in self.episodes[:8])}"
            + (f", ... ({len(self.episodes)} in all)" if len(self.episodes) > 8 else "")
            + " (each with /frame and /time); pick one in the viewer's time panel to switch episode.",
            self.numbering_line(),
            *self.left_out_lines(),
            self.sink,
        ]

    def wait(self) -> None:
        """Keeps a ``--serve`` server up until Ctrl-C, then shuts it down."""
        if self.url is None or self.recording is None:
            return
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            logger.info("Stopping the viewer servers.")
        finally:
            self.recording.disconnect()


def _load_for_inspect(config: InspectConfig) -> tuple[RetrievalOutput, dict, LatentMap | None]:
    """The output, the datasets its frames come from, and the latent map (None without the side files).

    A LeRobotDataset with the ``sbr.*`` columns but without ``sbr_report.json`` (what
    ``lerobot-edit-dataset`` leaves of an output) is read from its columns; anything else goes through
    :func:`load_retrieval_output` and its errors.
    """
    where = config.dataset
    root = resolve_output_root(where.path, where.root)
    if not (root / REPORT_NAME).exists() and has_sbr_columns(root):
        output, sources = load_columns_output(root, where.path if where.root is not None else None)
        return output, sources, None
    output = load_retrieval_output(root)
    prior_roots = parse_name_map(where.prior_roots, "--prior-root", "NAME=FOLDER", "p1=/data/play")
    sources = load_source_datasets(output, where.source_root, where.expert_root, prior_roots)
    return output, sources, latent_map(output.arrays["latents"], config.latent_map)


def _blueprint(output: RetrievalOutput, sources: dict, lmap: LatentMap | None, views: list[EpisodeView]):
    """The layout, its time panel on the first logged episode with retrieved frames."""
    table = output.table
    interesting = [v for v in views if (table.step[v.rows] >= 0).any()] or views
    return make_blueprint(
        [camera_name(k) for k in output_cameras(sources[MAIN_SOURCE])],
        interesting[0].timeline if interesting else None,
        None if lmap is None else lmap.description,
        output.report,
        num_steps=max(table.num_steps, len(table.criterion)),
    )


def _recording_name(output: RetrievalOutput) -> str:
    name = output.report.get("output", {}).get("repo_id") or output.root.name
    if output.from_columns:
        return f"{name} (from its sbr.* columns)"
    return f"{name} ({criterion_names(output.report)[1]}={output.table.threshold:g})"


def _log_episodes(episode_logger: RecordingLogger, views: list[EpisodeView]) -> int:
    """Logs every episode; returns the number of camera images logged."""
    images = 0
    for i, view in enumerate(views):
        logger.info("Logging %s (%d/%d, %d frames)", view.label, i + 1, len(views), len(view.rows))
        images += episode_logger.log_episode(view)
    return images


def run_inspect(config: InspectConfig) -> InspectResult:
    """Logs a retrieval output to Rerun (file, local viewer or web viewer).

    Reads ``sbr_report.json`` and ``sbr_frames.npz`` of the output and the source dataset the report names;
    recomputes nothing and loads no model. With a served viewer, the servers keep running in this process:
    call :meth:`InspectResult.wait` to block until Ctrl-C.

    Raises:
        SBRError: The folder is not a retrieval output, its source dataset is missing or changed, or an option
            is invalid.
    """
    import rerun as rr

    t0 = time.perf_counter()
    config.validate()
    output, sources, lmap = _load_for_inspect(config)
    prefixes = episode_names(output.report)
    chosen = config.episodes
    selection = select_episodes(chosen.select, chosen.sample, chosen.seed, output.table, prefixes)
    views = episode_views(output.table, sources, selection.chosen, output.from_columns, prefixes)
    rec = rr.RecordingStream(APPLICATION_ID, make_default=False, make_thread_default=False)
    sink, grpc_uri = open_sink(rec, config.viewer, _blueprint(output, sources, lmap, views))
    episode_logger = RecordingLogger(rec, output, sources, lmap, config.camera)
    rec.send_recording_name(_recording_name(output))
    episode_logger.log_static(views)
    images = _log_episodes(episode_logger, views)
    rec.flush()
    serving = isinstance(config.viewer, ServeViewer) and grpc_uri is not None
    if serving:  # only once everything is logged, so the page never shows a half-written recording
        serve_web_viewer(config.viewer, grpc_uri)
    else:
        rec.disconnect()
    return InspectResult(
        output_root=output.root,
        episodes=views,
        frames=int(sum(len(v.rows) for v in views)),
        images=images,
        sink=sink,
        seconds=time.perf_counter() - t0,
        url=web_url(config.viewer, grpc_uri) if serving else None,
        recording=rec if serving else None,
        from_columns=output.from_columns,
        selection=selection,
        frame_sizes=episode_logger.frame_sizes,
    )
