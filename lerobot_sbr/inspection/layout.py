"""The viewer layout of an `inspect` recording: a Rerun blueprint of cameras, text, series and the map."""

from __future__ import annotations

from lerobot_sbr.inspection.output import criterion_names


def camera_name(key: str) -> str:
    """``observation.images.top`` -> ``top``."""
    return key.removeprefix("observation.images.")


def _series_views(report: dict, num_steps: int, with_criterion: bool) -> list:
    """The middle column: F per step (when stored), weight, step, lanes, state and action, each its own
    panel and y-axis (the weight's 0-1 line is no longer flattened beside the step dots)."""
    import rerun.blueprint as rrb

    crit, thr = criterion_names(report)
    views = [
        rrb.TimeSeriesView(
            origin="sbr/weight", name="Weight (sbr.weight)", axis_y=rrb.ScalarAxis(range=(0.0, 1.05))
        ),
        rrb.TimeSeriesView(
            origin="sbr/step",
            name="Retrieval step (sbr.step, retrieved frames)",
            axis_y=rrb.ScalarAxis(range=(-0.5, max(num_steps, 1) - 0.5)),
        ),
        rrb.StateTimelineView(origin="sbr/lanes", name="Frames and retrieved segments"),
        rrb.TimeSeriesView(contents=["robot/state", "robot/environment_state"], name="State"),
        rrb.TimeSeriesView(origin="robot/action", name="Action"),
    ]
    if with_criterion:
        name = f"{crit} per retrieval step, {thr} line"
        views.insert(0, rrb.TimeSeriesView(origin="sbr/similarity", name=name))
    return views


def make_blueprint(
    camera_names: list[str],
    timeline: str | None,
    map_description: str | None,
    report: dict,
    num_steps: int = 1,
):
    """The layout: cameras and text left; similarity, weight, step, lanes, proprio and action middle; the
    map right. The time panel starts on ``timeline``. With ``map_description`` None (an output read from
    its columns alone) there is no F panel, and the right column explains what is missing."""
    import rerun.blueprint as rrb

    cameras = [rrb.Spatial2DView(origin=f"camera/{name}", name=name) for name in camera_names]
    left_top = cameras[0] if len(cameras) == 1 else rrb.Grid(*cameras) if cameras else None
    text = rrb.Tabs(
        rrb.TextDocumentView(origin="episode/info", name="Episode"),
        rrb.TextDocumentView(origin="report", name="Retrieval"),
    )
    left = rrb.Vertical(left_top, text, row_shares=[3, 2]) if left_top is not None else text
    series = _series_views(report, num_steps, with_criterion=map_description is not None)
    middle = rrb.Vertical(*series, row_shares=[3, 2, 2, 2, 2, 2][-len(series) :])
    if map_description is None:
        right = rrb.TextDocumentView(origin="report", name="Retrieval (from the dataset's columns)")
    else:
        right = rrb.Spatial2DView(origin="latent_map", name=f"Latent map ({map_description})")
    return rrb.Blueprint(
        rrb.Horizontal(left, middle, right, column_shares=[2, 3, 3]),
        rrb.TimePanel(timeline=f"{timeline}/frame" if timeline else None),
        rrb.SelectionPanel(state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
    )
