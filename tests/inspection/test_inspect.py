"""`lerobot-sbr inspect` and the report figures, on real retrieval outputs (the session's ``main_run``).

Recordings are saved to ``.rrd`` files and read back with Rerun's reader, ``rerun.experimental.RrdReader``.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from conftest import MAIN_RUN_ARGS, VENV_BIN, CliResult

from lerobot_sbr.constants import ARRAYS_NAME, REPORT_NAME
from lerobot_sbr.errors import SBRError
from lerobot_sbr.inspection.command import config_from_args, inspect_command
from lerobot_sbr.inspection.output import RETRIEVED
from lerobot_sbr.inspection.recording import run_inspect

CAMERA = "/camera/top"


def inspect_cli(args: list) -> CliResult:
    """`lerobot-sbr inspect ARGS` through the subcommand's own parser and handler, with the CLI's error
    handling (SBRError: message on stderr, exit code 2)."""
    parsed = argparse.Namespace(command="inspect", rest=[str(a) for a in args])
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = inspect_command(parsed)
        except SBRError as e:
            print(f"lerobot-sbr inspect: error: {e}", file=sys.stderr)
            rc = 2
    return CliResult(rc, out.getvalue(), err.getvalue())


class Rrd:
    """A saved recording read back chunk by chunk, as rows of (timeline values, component values)."""

    def __init__(self, path: Path):
        from rerun.experimental import RrdReader

        reader = RrdReader(path)
        self.blueprints = reader.blueprints()
        self.chunks: dict[str, list] = {}
        for chunk in reader.store().stream():
            self.chunks.setdefault(chunk.entity_path, []).append(chunk)

    @property
    def entities(self) -> set[str]:
        return set(self.chunks)

    @property
    def timelines(self) -> set[str]:
        return {t for chunks in self.chunks.values() for c in chunks for t in c.timeline_names}

    def rows(self, entity: str, timeline: str | None = None, static: bool = False) -> list[dict]:
        """Rows of ``entity``: static ones, or those on ``timeline`` sorted by it (all timelines if None)."""
        out = []
        for chunk in self.chunks.get(entity, []):
            if chunk.is_static != static or (timeline is not None and timeline not in chunk.timeline_names):
                continue
            data = chunk.to_record_batch().to_pydict()
            data.pop("rerun.controls.RowId", None)
            n = len(next(iter(data.values())))
            out += [{k: v[i] for k, v in data.items()} for i in range(n)]
        return sorted(out, key=lambda r: r[timeline]) if timeline else out


def episode_timelines(report: dict) -> dict[int, str]:
    experts = set(report["expert_episodes"])
    return {
        e: f"ep{e:03d}" + ("_expert" if e in experts else "")
        for e in sorted(experts | set(report["imperfect_episodes"]))
    }


def npz(run) -> dict[str, np.ndarray]:
    with np.load(run.output_root / ARRAYS_NAME) as f:
        return {k: f[k] for k in f.files}


def imperfect_rows_of(arrays: dict, episode: int) -> np.ndarray:
    """Positions in the imperfect arrays (step, weight, f_values columns) of one source episode."""
    rows = arrays["imperfect_rows"]
    return np.flatnonzero(arrays["episode_index"][rows] == episode)


@pytest.fixture(scope="module")
def full_recording(main_run, tmp_path_factory):
    """Every episode of ``main_run`` logged to an .rrd file and read back."""
    path = tmp_path_factory.mktemp("inspect") / "all.rrd"
    result = run_inspect(config_from_args([main_run.output_root, "--episodes", "all", "--save", path]))
    return result, Rrd(path)


@pytest.mark.slow
def test_recording_has_every_episode_on_its_own_timelines(main_run, full_recording):
    result, rrd = full_recording
    report = main_run.report
    names = episode_timelines(report)
    assert rrd.timelines == {f"{n}/{kind}" for n in names.values() for kind in ("frame", "time")}
    expected = {
        CAMERA,
        "/robot/state",
        "/robot/environment_state",
        "/robot/action",
        "/sbr/similarity/step_00",
        "/sbr/similarity/threshold",
        "/sbr/weight",
        "/sbr/step",
        "/sbr/lanes/frames",
        "/sbr/lanes/segments",
        "/latent_map/expert",
        "/latent_map/retrieved",
        "/latent_map/current",
        "/latent_map/episode",
        "/episode/info",
        "/report",
    }
    assert expected <= rrd.entities
    assert rrd.blueprints, "the default blueprint is saved with the recording"
    arrays = npz(main_run)
    for episode, name in names.items():
        frames = rrd.rows(CAMERA, f"{name}/frame")
        assert [r[f"{name}/frame"] for r in frames] == list(range(30))
        assert all(r["EncodedImage:media_type"] == ["image/jpeg"] for r in frames)
        times = [r[f"{name}/time"].total_seconds() for r in frames]
        np.testing.assert_allclose(times, np.arange(30) / 10.0, atol=1e-5)  # toy_video runs at 10 fps
        (info,) = rrd.rows("/episode/info", f"{name}/frame")
        is_expert = episode in report["expert_episodes"]
        assert ("EXPERT" in info["TextDocument:text"][0]) == is_expert
        # Expert episodes are the reference set: no F is logged for them.
        assert bool(rrd.rows("/sbr/similarity/step_00", f"{name}/frame")) != is_expert
        current = rrd.rows("/latent_map/current", f"{name}/frame")
        assert len(current) == 30
    assert result.frames == result.images == len(arrays["latents"]) == 300
    assert sum(len(rrd.rows(CAMERA, f"{n}/frame")) for n in names.values()) == 300
    # The latent map holds every frame once, retrieved frames with class id RETRIEVED + step.
    points = {
        g: rrd.rows(f"/latent_map/{g}", static=True) for g in ("expert", "retrieved", "reached", "rejected")
    }
    total = sum(len(r[0]["Points2D:positions"]) for r in points.values() if r)
    assert total == 300
    assert len(points["expert"][0]["Points2D:positions"]) == int(arrays["is_expert"].sum())
    retrieved_ids = sorted(points["retrieved"][0]["Points2D:class_ids"])
    steps = arrays["step"]
    assert retrieved_ids == sorted(RETRIEVED + steps[steps >= 0])


@pytest.mark.slow
def test_logged_ranges_steps_weights_and_f_match_the_report(main_run, full_recording):
    _, rrd = full_recording
    report = main_run.report
    arrays = npz(main_run)
    names = episode_timelines(report)
    assert report["segments"], "main_run retrieves segments"
    for episode in report["imperfect_episodes"]:
        tl = f"{names[episode]}/frame"
        # Segments: a labelled state from `start`, reset ("") after `end`.
        changes = [(r[tl], r["StateChange:state"][0]) for r in rrd.rows("/sbr/lanes/segments", tl)]
        logged, open_at, label = [], None, None
        for frame, state in changes + [(30, "")]:
            if open_at is not None:
                logged.append((open_at, frame - 1, label))
            open_at, label = (frame, state) if state else (None, None)
        expected = [s for s in report["segments"] if s["source_episode"] == episode]
        assert [(a, b) for a, b, _ in logged] == [(s["start"], s["end"]) for s in expected]
        for (_, _, text), seg in zip(logged, expected, strict=True):
            assert f"output ep {seg['output_episode']}" in text
        # Per-frame retrieval step (retrieved frames only), weight and F per step.
        cols = imperfect_rows_of(arrays, episode)
        step, weight = arrays["step"][cols], arrays["weight"][cols]
        logged_steps = {r[tl]: r["Scalars:scalars"][0] for r in rrd.rows("/sbr/step", tl)}
        assert logged_steps == {f: float(s) for f, s in enumerate(step) if s >= 0}
        logged_weight = [r["Scalars:scalars"][0] for r in rrd.rows("/sbr/weight", tl)]
        assert logged_weight == pytest.approx(weight.tolist())
        for k, f_k in enumerate(arrays["f_values"]):
            logged_f = [r["Scalars:scalars"][0] for r in rrd.rows(f"/sbr/similarity/step_{k:02d}", tl)]
            assert logged_f == pytest.approx(f_k[cols].tolist(), abs=1e-6)
        threshold = [r["Scalars:scalars"][0] for r in rrd.rows("/sbr/similarity/threshold", tl)]
        assert threshold == pytest.approx([float(arrays["delta"])] * 30)
        # Frame lanes: a retrieved frame's lane reads "retrieved at step k".
        lane = dict((r[tl], r["StateChange:state"][0]) for r in rrd.rows("/sbr/lanes/frames", tl))
        state, per_frame = None, []
        for f in range(30):
            state = lane.get(f, state)
            per_frame.append(state)
        for f, s in enumerate(step):
            if s >= 0:
                assert per_frame[f] == f"retrieved at step {s}"
    for episode in report["expert_episodes"]:
        tl = f"{names[episode]}/frame"
        assert [r["Scalars:scalars"][0] for r in rrd.rows("/sbr/weight", tl)] == [1.0] * 30
        assert not rrd.rows("/sbr/lanes/segments", tl)


@pytest.mark.slow
def test_episodes_flag_limits_what_is_logged(main_run, toy_video, tmp_path):
    from PIL import Image

    from lerobot_sbr.datasets.camera_frames import decode_episode_frames
    from lerobot_sbr.datasets.reading import load_lerobot_dataset

    path = tmp_path / "some.rrd"
    result = inspect_cli(
        [main_run.output_root, "--episodes", "1,5-6", "--save", path, "--latent-map", "tsne"]
    )
    assert result.rc == 0, result.err
    assert "Logged 3 episode(s), 90 frames and 90 camera images" in result.out
    assert "Episode numbers (--episodes, timelines ep*): the source dataset's, not the output's" in result.out
    rrd = Rrd(path)
    assert {t.split("/")[0] for t in rrd.timelines} == {"ep001_expert", "ep005", "ep006"}
    rows = rrd.rows(CAMERA)
    assert len(rows) == 90
    # The logged JPEGs are the source's frames (lossy, so close, not equal).
    dataset = load_lerobot_dataset(toy_video.repo_id, toy_video.root)
    source = decode_episode_frames(dataset, "observation.images.top", 5, slice(150, 180))
    logged = [
        np.asarray(Image.open(io.BytesIO(bytes(r["EncodedImage:blob"][0]))).convert("RGB"))
        for r in rrd.rows(CAMERA, "ep005/frame")
    ]
    assert len(logged) == 30 and logged[0].shape == source[0].shape
    assert np.abs(np.stack(logged).astype(int) - source.astype(int)).mean() < 8
    # The latent map still shows every frame; the t-SNE option is named in the report text.
    points = [
        r
        for g in ("expert", "retrieved", "reached", "rejected")
        for r in rrd.rows(f"/latent_map/{g}", static=True)
    ]
    assert sum(len(r["Points2D:positions"]) for r in points) == 300
    assert np.isfinite(np.concatenate([np.asarray(r["Points2D:positions"]) for r in points])).all()
    assert "t-SNE" in rrd.rows("/report", static=True)[0]["TextDocument:text"][0]


@pytest.mark.slow
def test_separate_expert_dataset_episodes_have_their_own_timelines(expert_repo_run, tmp_path):
    path = tmp_path / "experts.rrd"
    result = inspect_cli([expert_repo_run.output_root, "--episodes", "4,e0-1", "--save", path])
    assert result.rc == 0, result.err
    rrd = Rrd(path)
    assert {t.split("/")[0] for t in rrd.timelines} == {"ep004", "expert_ds_ep000", "expert_ds_ep001"}
    for name in ("ep004", "expert_ds_ep000", "expert_ds_ep001"):
        assert len(rrd.rows(CAMERA, f"{name}/frame")) == 30
    (info,) = rrd.rows("/episode/info", "expert_ds_ep001/frame")
    assert info["TextDocument:text"][0].startswith("# expert-dataset episode 1: EXPERT")
    # Every episode of the main dataset is imperfect here, so none is marked expert.
    assert not any(t.startswith("ep") and "expert" in t for t in rrd.timelines)
    result = inspect_cli([expert_repo_run.output_root, "--episodes", "e7", "--save", path])
    assert result.rc == 2 and "expert-dataset episodes e0-e2" in result.err


def test_not_a_retrieval_output_is_refused(toy_video, tmp_path):
    result = inspect_cli([toy_video.root, "--save", tmp_path / "x.rrd"])
    assert result.rc == 2
    assert "is a LeRobotDataset, but not one `lerobot-sbr retrieve` wrote" in result.err
    assert REPORT_NAME in result.err
    empty = tmp_path / "empty"
    empty.mkdir()
    result = inspect_cli([empty, "--save", tmp_path / "x.rrd"])
    assert result.rc == 2 and "is not a LeRobotDataset" in result.err
    result = inspect_cli([tmp_path / "nowhere", "--save", tmp_path / "x.rrd"])
    assert result.rc == 2 and "neither a folder nor a dataset in the LeRobot cache" in result.err
    assert not (tmp_path / "x.rrd").exists()


def _copy_output(run, dest: Path, source_root: str | None = None) -> Path:
    """The report and arrays of ``run`` in a new folder, the report pointing at ``source_root``."""
    dest.mkdir()
    report = json.loads((run.output_root / REPORT_NAME).read_text())
    if source_root is not None:
        report["source"]["root"] = source_root
        report["sources"][0]["root"] = source_root
    (dest / REPORT_NAME).write_text(json.dumps(report))
    shutil.copy(run.output_root / ARRAYS_NAME, dest / ARRAYS_NAME)
    return dest


def test_missing_source_dataset_names_the_fix(main_run, tmp_path):
    gone = tmp_path / "moved_away"
    out = _copy_output(main_run, tmp_path / "out", str(gone))
    result = inspect_cli([out, "--save", tmp_path / "x.rrd"])
    assert result.rc == 2
    assert f"at {gone}) is missing" in result.err and "--source-root" in result.err
    assert not (tmp_path / "x.rrd").exists()
    # --source-root points inspect at the dataset's new place.
    result = inspect_cli(
        [out, "--save", tmp_path / "x.rrd", "--source-root", main_run.source.root, "--episodes", 5]
    )
    assert result.rc == 0, result.err
    assert len(Rrd(tmp_path / "x.rrd").rows(CAMERA)) == 30


def test_changed_source_dataset_is_refused(main_run, experts_plain, tmp_path):
    result = inspect_cli(
        [main_run.output_root, "--save", tmp_path / "x.rrd", "--source-root", experts_plain.root]
    )
    assert result.rc == 2
    assert "no longer matches this retrieval" in result.err and "90 frames in 3 episodes" in result.err


def test_damaged_or_old_outputs_are_refused(main_run, tmp_path):
    out = _copy_output(main_run, tmp_path / "old")
    (out / ARRAYS_NAME).unlink()
    with pytest.raises(SBRError, match="no sbr_frames.npz .* older lerobot-sbr"):
        run_inspect(config_from_args([out, "--save", tmp_path / "x.rrd"]))
    (out / ARRAYS_NAME).write_bytes(b"not a zip file")
    with pytest.raises(SBRError, match="is damaged"):
        run_inspect(config_from_args([out, "--save", tmp_path / "x.rrd"]))
    arrays = npz(main_run)
    del arrays["f_values"]
    np.savez(out / ARRAYS_NAME, **arrays)
    with pytest.raises(SBRError, match=r"lacks \['f_values'\]"):
        run_inspect(config_from_args([out, "--save", tmp_path / "x.rrd"]))


def test_bad_options_are_refused(main_run, tmp_path):
    rrd = tmp_path / "x.rrd"
    result = inspect_cli([main_run.output_root, "--episodes", "4,42", "--save", rrd])
    assert result.rc == 2 and "names ['42']" in result.err and "episodes 0-9" in result.err
    result = inspect_cli([main_run.output_root, "--episodes", "3-x", "--save", rrd])
    assert result.rc == 2 and "Cannot read --episodes" in result.err
    result = inspect_cli([main_run.output_root, "--save", tmp_path / "x.txt"])
    assert result.rc == 2 and "takes a .rrd file" in result.err
    result = inspect_cli([main_run.output_root, "--save", rrd, "--jpeg-quality", "0"])
    assert result.rc == 2 and "--jpeg-quality" in result.err
    result = inspect_cli([main_run.output_root, "--save", rrd, "--serve"])
    assert result.rc == 2 and "Choose one of --save FILE.rrd, --spawn and --serve" in result.err
    assert not rrd.exists()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_serve_starts_a_web_viewer(main_run, tmp_path):
    """`lerobot-sbr inspect --serve` as a user runs it: a process that serves until it is stopped.

    Its output goes to a file, not a pipe (a pipe nobody reads blocks the process once it is full), and
    the page is fetched without the environment's HTTP proxy (a proxy cannot reach this machine's
    loopback)."""
    web, grpc = _free_port(), _free_port()
    cmd = [
        str(VENV_BIN / "lerobot-sbr"),
        "inspect",
        str(main_run.output_root),
        "--serve",
        "--port",
        str(web),
        "--grpc-port",
        str(grpc),
        "--episodes",
        "5",
    ]
    log = tmp_path / "serve.log"
    direct = urllib.request.build_opener(urllib.request.ProxyHandler({}))
    with open(log, "w") as out_file:
        proc = subprocess.Popen(cmd, stdout=out_file, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 180
        status, error = None, None
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                with direct.open(f"http://127.0.0.1:{web}/", timeout=5) as page:
                    status = page.status
                    break
            except OSError as e:
                error = e
                time.sleep(1)
        assert status == 200, (
            f"web viewer did not answer on port {web} (exit code {proc.poll()}, last error {error!r}); "
            f"its output:\n{log.read_text()[-4000:]}"
        )
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    out = log.read_text()
    assert f"http://localhost:{web}/?url=rerun%2Bhttp" in out and str(grpc) in out, out
    assert f"-L {web}:localhost:{web}" in out, out


# ---------------------------------------------------------------------------------------------------------
# Report figures
# ---------------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def other_delta_run(cli, toy_video, camera_args, fast_args, tmp_path_factory):
    """``main_run`` again with δ = 0.95 instead of 0.9 (same data, world model settings and seed)."""
    out = tmp_path_factory.mktemp("delta_run") / "out"
    args = list(MAIN_RUN_ARGS)
    args[args.index("--delta") + 1] = "0.95"
    result = cli(
        [
            "retrieve",
            *toy_video.args(),
            *fast_args,
            *args,
            *camera_args,
            "--output-root",
            out,
            "--output-repo-id",
            "test/inspect_delta",
        ]
    )
    assert result.rc == 0, result.err
    return out


def _figures(run_root: Path, dest: Path) -> list[Path]:
    from lerobot_sbr.inspection.figures import write_report_figures

    dest.mkdir()
    report = json.loads((run_root / REPORT_NAME).read_text())
    with np.load(run_root / ARRAYS_NAME) as arrays:
        return write_report_figures(dest, report, arrays)


@pytest.mark.slow
def test_report_figures_are_images_that_depend_on_delta(main_run, other_delta_run, tmp_path):
    from PIL import Image

    first = _figures(main_run.output_root, tmp_path / "d090")
    second = _figures(other_delta_run, tmp_path / "d095")
    assert [p.name for p in first] == [p.name for p in second] == ["sbr_similarity.png", "sbr_latent_map.png"]
    for a, b in zip(first, second, strict=True):
        for path in (a, b):
            with Image.open(path) as img:
                img.verify()
            with Image.open(path) as img:
                assert img.format == "PNG" and min(img.size) >= 400
        pixels_a = np.asarray(Image.open(a).convert("RGB"))
        pixels_b = np.asarray(Image.open(b).convert("RGB"))
        assert pixels_a.shape != pixels_b.shape or np.abs(pixels_a.astype(int) - pixels_b).sum() > 0, a.name


def test_report_figures_without_matplotlib_warn_and_write_nothing(main_run, tmp_path, monkeypatch, caplog):
    from lerobot_sbr.inspection.figures import write_report_figures

    monkeypatch.setitem(sys.modules, "matplotlib", None)  # makes `import matplotlib` raise ImportError
    with np.load(main_run.output_root / ARRAYS_NAME) as arrays:
        assert write_report_figures(tmp_path, main_run.report, arrays) == []
    assert "matplotlib is not installed" in caplog.text
    assert not list(tmp_path.iterdir())
