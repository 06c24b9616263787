"""Logging one retrieval output to a Rerun recording stream: the static parts once, then each episode on
its own timelines (cameras, series, lanes, segments, its path through the latent map)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lerobot_sbr.datasets.camera_frames import camera_keys
from lerobot_sbr.datasets.reading import SourceData
from lerobot_sbr.datasets.retrieval_output import MAIN_SOURCE, segments_of
from lerobot_sbr.errors import SBRError
from lerobot_sbr.inspection.config import CameraConfig
from lerobot_sbr.inspection.episodes import EpisodeView
from lerobot_sbr.inspection.latent_map import LatentMap
from lerobot_sbr.inspection.layout import camera_name
from lerobot_sbr.inspection.output import (
    CONTEXT,
    CURRENT_COLOR,
    EXPERT,
    REACHED,
    REJECTED,
    RETRIEVED,
    THRESHOLD_COLOR,
    FrameTable,
    RetrievalOutput,
    class_color,
    class_label,
    criterion_names,
    step_color,
)
from lerobot_sbr.inspection.recording_text import episode_markdown, report_markdown, segment_label

JPEG = "image/jpeg"
# Readable on the viewer's light and dark themes alike.
WEIGHT_COLOR = (31, 119, 180)
STEP_POINT_COLOR = (214, 95, 0)
LATENT_GROUPS = {"expert": [EXPERT], "retrieved": None, "reached": [REACHED], "rejected": [REJECTED]}


def _dim_names(feature: dict, width: int, prefix: str) -> list[str]:
    names = feature.get("names")
    if isinstance(names, dict) and len(names) == 1:
        names = next(iter(names.values()))
    if isinstance(names, list | tuple) and len(names) == width and all(isinstance(n, str) for n in names):
        return [str(n) for n in names]
    return [f"{prefix}[{i}]" for i in range(width)]


def _jpeg(frame: np.ndarray, quality: int) -> bytes:
    import cv2

    if frame.ndim == 3 and frame.shape[-1] == 4:
        frame = frame[..., :3]
    if frame.ndim == 3 and frame.shape[-1] == 3:
        frame = np.ascontiguousarray(frame[..., ::-1])  # RGB -> BGR for OpenCV
    ok, buf = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise SBRError(f"Could not JPEG-encode a camera frame of shape {frame.shape}.")
    return buf.tobytes()


def scaled_size(height: int, width: int, max_size: int | None) -> tuple[int, int]:
    """``(height, width)`` with the longest side at most ``max_size`` (aspect ratio kept, never enlarged;
    None: unchanged)."""
    longest = max(height, width)
    if max_size is None or longest <= max_size:
        return height, width
    scale = max_size / longest
    return max(1, round(height * scale)), max(1, round(width * scale))


def downscale(frame: np.ndarray, max_size: int | None) -> np.ndarray:
    """A ``(H, W[, C])`` uint8 frame with its longest side at most ``max_size``: OpenCV's area filter by the
    whole factor that fits (its fast case; other factors cost 10x more), then bilinear for the rest (less
    than 2x, where bilinear does not alias)."""
    import cv2

    height, width = scaled_size(frame.shape[0], frame.shape[1], max_size)
    if (height, width) == frame.shape[:2]:
        return frame
    factor = min(frame.shape[0] // height, frame.shape[1] // width)
    if factor >= 2:
        size = (frame.shape[1] // factor, frame.shape[0] // factor)
        frame = cv2.resize(frame, size, interpolation=cv2.INTER_AREA)
    if (height, width) == frame.shape[:2]:
        return frame
    return cv2.resize(frame, (width, height), interpolation=cv2.INTER_LINEAR)


def _runs(values: np.ndarray) -> list[tuple[int, int]]:
    """``(start, stop)`` index ranges of equal consecutive values."""
    if len(values) == 0:
        return []
    cuts = np.flatnonzero(values[1:] != values[:-1]) + 1
    bounds = np.concatenate([[0], cuts, [len(values)]])
    return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


def lane_classes(table: FrameTable, view: EpisodeView, report: dict) -> np.ndarray:
    """Frame classes of one episode for the lanes: the frame table's, with context frames marked."""
    classes = table.category[view.rows].copy()
    if view.is_expert:
        return classes
    frames = table.frame[view.rows]
    for seg in segments_of(report, view.episode, view.source):
        inside = (frames >= int(seg["start"])) & (frames <= int(seg["end"])) & (classes < RETRIEVED)
        classes[inside] = CONTEXT
    return classes


def all_classes(num_steps: int) -> list[int]:
    """Every frame class, for legends and annotation contexts."""
    return [EXPERT, *(RETRIEVED + k for k in range(num_steps)), CONTEXT, REACHED, REJECTED]


@dataclass
class _EpisodeTimes:
    """An episode's frame and time timelines, for ``send_columns`` indexes."""

    view: EpisodeView
    frames: np.ndarray
    seconds: np.ndarray

    def at(self, mask: np.ndarray | None = None) -> list:
        """The time columns of every frame, or of the frames where ``mask`` holds."""
        import rerun as rr

        keep = slice(None) if mask is None else mask
        return [
            rr.TimeColumn(self.view.frame_timeline, sequence=self.frames[keep]),
            rr.TimeColumn(self.view.time_timeline, duration=self.seconds[keep]),
        ]


class RecordingLogger:
    """Logs one retrieval output to a Rerun recording stream."""

    def __init__(
        self, rec, output: RetrievalOutput, sources: dict, lmap: LatentMap | None, camera: CameraConfig
    ):
        """Args: the recording stream, the retrieval output, its source datasets (by source id), the latent
        map of every frame (None without stored latents) and how camera frames are logged."""
        self.rec = rec
        self.output = output
        self.table = output.table
        self.sources = sources
        self.lmap = lmap
        self.camera = camera
        self.frame_sizes: dict[str, tuple[tuple[int, int], tuple[int, int]]] = {}  # camera: (decoded, logged)
        self.timestamps = {
            s: np.asarray(
                d.dataset.hf_dataset.with_format("numpy", columns=["timestamp"])[:]["timestamp"],
                dtype=np.float64,
            ).reshape(-1)
            for s, d in sources.items()
        }
        self.cameras = output_cameras(sources[MAIN_SOURCE])
        self.num_steps = max(self.table.num_steps, len(self.table.criterion))

    def log_static(self, views: list[EpisodeView]) -> None:
        """Legends, series styles, the latent map and the report text."""
        import rerun as rr

        rec, table = self.rec, self.table
        classes = all_classes(self.num_steps)
        rec.log(
            "/",
            rr.AnnotationContext([(c, class_label(c), class_color(c, self.num_steps)) for c in classes]),
            static=True,
        )
        crit, thr = criterion_names(self.output.report)
        for k in range(len(table.criterion)):
            rec.log(
                f"sbr/similarity/step_{k:02d}",
                rr.SeriesLines(names=f"{crit} at step {k}", colors=step_color(k, self.num_steps), widths=1.5),
                static=True,
            )
        if len(table.criterion):
            rec.log(
                "sbr/similarity/threshold",
                rr.SeriesLines(names=f"{thr} = {table.threshold:g}", colors=THRESHOLD_COLOR, widths=1.0),
                static=True,
            )
        rec.log("sbr/weight", rr.SeriesLines(names="weight", colors=WEIGHT_COLOR, widths=2.0), static=True)
        rec.log(
            "sbr/step",
            rr.SeriesPoints(
                names="retrieval step", colors=STEP_POINT_COLOR, markers="circle", marker_sizes=3.0
            ),
            static=True,
        )
        rec.log(
            "sbr/lanes/frames",
            rr.StateConfiguration(
                values=[class_label(c) for c in classes],
                colors=[class_color(c, self.num_steps) for c in classes],
            ),
            static=True,
        )
        segments = list(self.output.report.get("segments", []))
        if segments:
            rec.log(
                "sbr/lanes/segments",
                rr.StateConfiguration(
                    values=[segment_label(s) for s in segments],
                    colors=[step_color(min(s["steps"] or [0]), self.num_steps) for s in segments],
                ),
                static=True,
            )
        main = self.sources[MAIN_SOURCE]
        for entity, feature_key, values in self._robot_blocks(main):
            rec.log(
                entity,
                rr.SeriesLines(names=_dim_names(_own_feature(main, feature_key), values.shape[1], entity)),
                static=True,
            )
        if self.lmap is not None:
            self._log_latent_points()
        rec.log(
            "report",
            rr.TextDocument(report_markdown(self.output, self.lmap), media_type="text/markdown"),
            static=True,
        )

    def _log_latent_points(self) -> None:
        """Every frame's latent, by group; retrieved and expert frames are drawn above the others."""
        import rerun as rr

        table, coords = self.table, self.lmap.coords
        draw_order = {"rejected": 1.0, "reached": 2.0, "retrieved": 4.0, "expert": 3.0}
        for group, ids in LATENT_GROUPS.items():
            mask = table.category >= RETRIEVED if ids is None else np.isin(table.category, ids)
            if mask.any():
                self.rec.log(
                    f"latent_map/{group}",
                    rr.Points2D(
                        coords[mask],
                        class_ids=table.category[mask],
                        radii=rr.Radius.ui_points(1.5 if group in ("rejected", "reached") else 2.5),
                        draw_order=draw_order[group],
                    ),
                    static=True,
                )
        self.rec.log(
            "latent_map/current",
            rr.Points2D.from_fields(colors=CURRENT_COLOR, radii=rr.Radius.ui_points(6.0), draw_order=100.0),
            static=True,
        )

    @staticmethod
    def _robot_blocks(data) -> list[tuple[str, str, np.ndarray]]:
        entity = {
            "observation.state": "robot/state",
            "observation.environment_state": "robot/environment_state",
        }
        blocks = [(entity[name], name, values) for name, values in data.blocks if name in entity]
        return blocks + [("robot/action", "action", data.actions)]

    def log_episode(self, view: EpisodeView) -> int:
        """Logs one episode on its own timelines; returns the number of camera images logged."""
        frames = self.table.frame[view.rows]
        seconds = self.timestamps[view.source][view.dataset_rows]
        times = _EpisodeTimes(view, frames, seconds)
        images = self._log_cameras(view, times)
        self._log_series(view, times)
        classes = lane_classes(self.table, view, self.output.report)
        self._log_lanes(classes, times)
        self._log_segments(view, frames, seconds)
        self._log_latent_path(view, classes, times)
        return images

    def _log_cameras(self, view: EpisodeView, times: _EpisodeTimes) -> int:
        import rerun as rr

        from lerobot_sbr.datasets.camera_frames import decode_episode_frames

        data, n, images = self.sources[view.source], len(view.rows), 0
        for key in self.cameras:
            pixels = decode_episode_frames(
                data.dataset, data.source_key(key), view.episode, view.dataset_rows
            )
            if len(pixels) != n:
                raise SBRError(
                    f"Camera {key} of {view.label} decoded {len(pixels)} frames for {n} dataset rows; the "
                    "video does not match the data files. Re-download the dataset."
                )
            blobs = self._encode(key, pixels)
            self.rec.send_columns(
                f"camera/{camera_name(key)}",
                indexes=times.at(),
                columns=rr.EncodedImage.columns(blob=blobs, media_type=[JPEG] * n),
            )
            images += n
        return images

    def _encode(self, key: str, pixels: np.ndarray) -> list[bytes]:
        """Each frame downscaled (``camera.max_size``) and JPEG-encoded; notes the sizes for the summary."""
        frames = [downscale(p, self.camera.max_size) for p in pixels]
        if frames:
            self.frame_sizes.setdefault(key, (tuple(pixels.shape[1:3]), tuple(frames[0].shape[:2])))
        return [_jpeg(f, self.camera.jpeg_quality) for f in frames]

    def _log_series(self, view: EpisodeView, times: _EpisodeTimes) -> None:
        """Proprio and actions, F per step and the threshold, the weight and the retrieval step."""
        import rerun as rr

        rec, table, n = self.rec, self.table, len(view.rows)
        for entity, _, values in self._robot_blocks(self.sources[view.source]):
            rec.send_columns(
                entity, indexes=times.at(), columns=rr.Scalars.columns(scalars=values[view.dataset_rows])
            )
        if not view.is_expert and len(table.criterion):
            for k, values in enumerate(table.criterion[:, view.rows]):
                rec.send_columns(
                    f"sbr/similarity/step_{k:02d}",
                    indexes=times.at(),
                    columns=rr.Scalars.columns(scalars=values),
                )
            rec.send_columns(
                "sbr/similarity/threshold",
                indexes=times.at(),
                columns=rr.Scalars.columns(scalars=np.full(n, table.threshold)),
            )
        rec.send_columns(
            "sbr/weight", indexes=times.at(), columns=rr.Scalars.columns(scalars=table.weight[view.rows])
        )
        steps = table.step[view.rows]
        retrieved = steps >= 0
        if retrieved.any():
            rec.send_columns(
                "sbr/step", indexes=times.at(retrieved), columns=rr.Scalars.columns(scalars=steps[retrieved])
            )

    def _log_lanes(self, classes: np.ndarray, times: _EpisodeTimes) -> None:
        import rerun as rr

        starts = [a for a, _ in _runs(classes)]
        lane_at = np.zeros(len(classes), dtype=bool)
        lane_at[starts] = True
        self.rec.send_columns(
            "sbr/lanes/frames",
            indexes=times.at(lane_at),
            columns=rr.StateChange.columns(state=[class_label(int(c)) for c in classes[starts]]),
        )

    def _log_latent_path(self, view: EpisodeView, classes: np.ndarray, times: _EpisodeTimes) -> None:
        """The episode's path through the latent map, its current point, and its description."""
        import rerun as rr

        first = np.zeros(len(view.rows), dtype=bool)
        first[0] = True
        if self.lmap is not None:
            coords = self.lmap.coords[view.rows]
            self.rec.send_columns(
                "latent_map/current", indexes=times.at(), columns=rr.Points2D.columns(positions=coords)
            )
            self.rec.send_columns(
                "latent_map/episode",
                indexes=times.at(first),
                columns=rr.LineStrips2D.columns(strips=[coords], colors=[(255, 255, 255, 110)]),
            )
        self.rec.send_columns(
            "episode/info",
            indexes=times.at(first),
            columns=rr.TextDocument.columns(
                text=[episode_markdown(self.output, view, classes)], media_type=["text/markdown"]
            ),
        )

    def _log_segments(self, view: EpisodeView, frames: np.ndarray, seconds: np.ndarray) -> None:
        """Each segment as a labelled range: its label from ``start`` to ``end``, a reset after ``end``."""
        import rerun as rr

        if view.is_expert:
            return
        position = {int(f): i for i, f in enumerate(frames)}
        dt = float(np.median(np.diff(seconds))) if len(seconds) > 1 else 0.0
        changes: dict[int, tuple[float, str]] = {}
        for seg in segments_of(self.output.report, view.episode, view.source):
            start, end = int(seg["start"]), int(seg["end"])
            after = end + 1
            after_s = seconds[position[after]] if after in position else seconds[position[end]] + dt
            changes.setdefault(after, (after_s, ""))
            changes[start] = (seconds[position[start]], segment_label(seg))
        if not changes:
            return
        keys = sorted(changes)
        self.rec.send_columns(
            "sbr/lanes/segments",
            indexes=[
                rr.TimeColumn(view.frame_timeline, sequence=keys),
                rr.TimeColumn(view.time_timeline, duration=[changes[k][0] for k in keys]),
            ],
            columns=rr.StateChange.columns(state=[changes[k][1] for k in keys]),
        )


def _own_feature(data: SourceData, key: str) -> dict:
    """The feature the output calls ``key``, as the dataset stores it (under its own name)."""
    return data.dataset.meta.features[data.key_map.get(key, key)]


def output_cameras(data: SourceData) -> list[str]:
    """The dataset's cameras under the output's names (a camera stored as ``observation.wrist_rgb`` and
    mapped to ``observation.images.wrist`` is ``observation.images.wrist``)."""
    output_name = {own: output for output, own in data.key_map.items()}
    return [output_name.get(k, k) for k in camera_keys(data.dataset, key_map=data.key_map)]
