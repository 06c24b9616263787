"""`lerobot-sbr inspect`'s config tree: the old spellings, ``--config_path``, bad input as one line, the
default episode selection and the frame downscaling (no dataset needed)."""

from __future__ import annotations

import typing

import numpy as np
import pytest
from conftest import run_cli

from lerobot_sbr.datasets.retrieval_output import MAIN_SOURCE
from lerobot_sbr.errors import SBRError
from lerobot_sbr.inspection.command import config_from_args
from lerobot_sbr.inspection.config import InspectConfig, SaveViewer, ServeViewer, SpawnViewer
from lerobot_sbr.inspection.episodes import EpisodeSelection, default_selection, select_episodes
from lerobot_sbr.inspection.latent_map import LATENT_MAPS
from lerobot_sbr.inspection.output import frame_table
from lerobot_sbr.inspection.recording import InspectResult
from lerobot_sbr.inspection.recording_logger import downscale, scaled_size


def _parse(*args) -> InspectConfig:
    return config_from_args([str(a) for a in args])


def test_readme_and_docs_command_lines_parse_as_they_did(tmp_path):
    out, tea = tmp_path / "pour_tea_sbr", tmp_path / "tea.rrd"
    config = _parse(out, "--save", tea)
    assert config.dataset.path == str(out) and config.viewer == SaveViewer(path=str(tea))
    config = _parse(out, "--episodes", "0-5,9")
    assert config.episodes.select == "0-5,9" and isinstance(config.viewer, SpawnViewer)
    config = _parse(out, "--serve", "--port", "9090")
    assert config.viewer == ServeViewer(port=9090, grpc_port=9876)
    config = _parse(out, "--episodes", "0-5", "--save", tea)
    assert (config.episodes.select, config.viewer.path) == ("0-5", str(tea))


def test_every_old_flag_sets_its_dotted_key(tmp_path):
    rrd = tmp_path / "x.rrd"
    old = _parse(
        *("--save", rrd, tmp_path / "out", "--root", tmp_path, "--episodes", "p1:0-3,e1"),
        *("--latent-map", "tsne", "--jpeg-quality", "40", "--source-root", tmp_path / "src"),
        *("--expert-root", tmp_path / "exp", "--prior-root", "p1=/data/a", "p2=/data/b"),
    )
    new = _parse(
        f"--dataset.path={tmp_path / 'out'}",
        f"--dataset.root={tmp_path}",
        "--episodes.select=p1:0-3,e1",
        "--latent_map=tsne",
        "--camera.jpeg_quality=40",
        f"--dataset.source_root={tmp_path / 'src'}",
        f"--dataset.expert_root={tmp_path / 'exp'}",
        "--dataset.prior_roots=[p1=/data/a,p2=/data/b]",
        "--viewer.type=save",
        f"--viewer.path={rrd}",
    )
    assert old == new
    assert new.dataset.prior_roots == ["p1=/data/a", "p2=/data/b"] and new.camera.jpeg_quality == 40
    serve = _parse("out", "--serve", "--port", "9000", "--grpc-port", "9001")
    assert serve.viewer == ServeViewer(port=9000, grpc_port=9001)
    # The old flags gave both ports to every viewer; the one a viewer does not take was ignored, still is.
    assert _parse("out", "--spawn", "--port", "9000", "--grpc-port", "9001").viewer == SpawnViewer(9001)
    assert _parse("out", "--save", rrd, "--grpc-port", "9001").viewer == SaveViewer(str(rrd))


def test_config_path_file_with_command_line_overrides(tmp_path):
    (tmp_path / "outputs" / "tea_sbr").mkdir(parents=True)
    path = tmp_path / "inspect.yaml"
    path.write_text(
        "dataset:\n  path: outputs/tea_sbr\n  source_root: data/tea\n"
        "episodes:\n  sample: 2\n  seed: 7\ncamera:\n  max_size: null\nlatent_map: tsne\n"
    )
    config = _parse("--config_path", path, "--episodes.sample=3", "--save", tmp_path / "x.rrd")
    assert config.dataset.path == str(tmp_path / "outputs" / "tea_sbr")  # relative to the file's folder
    assert config.dataset.source_root == str(tmp_path / "data" / "tea")
    assert (config.episodes.sample, config.episodes.seed) == (3, 7)
    assert config.camera.max_size is None and config.latent_map == "tsne"
    assert isinstance(config.viewer, SaveViewer)


def test_latent_map_choices_are_the_latent_maps():
    hint = typing.get_type_hints(InspectConfig)["latent_map"]
    assert typing.get_args(hint) == tuple(LATENT_MAPS)


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--save", "x.rrd"], ["Name the retrieval output", "lerobot-sbr inspect OUTPUT_FOLDER"]),
        (["a", "b", "--save", "x.rrd"], ["Unexpected argument 'b'"]),
        (["out", "--save", "x.rrd", "--serve"], ["Choose one of --save FILE.rrd, --spawn and --serve"]),
        (["out", "--save", "x.txt"], ["takes a .rrd file"]),
        (["out", "--save", "x.rrd", "--jpeg-quality", "0"], ["--jpeg-quality", "1-100"]),
        (["out", "--save", "x.rrd", "--latent-map", "umap"], ["latent_map", "pca", "tsne"]),
        (["out", "--serve", "--port", "web"], ["viewer.port", "--help"]),
        (["out", "--serve", "--port", "9000", "--grpc-port", "9000"], ["must differ"]),
        (["out", "--save", "x.rrd", "--episodes.sample=-1"], ["--episodes.sample", "--episodes all"]),
        (["out", "--save", "x.rrd", "--camera.max_size=4"], ["--camera.max_size", "null"]),
        (["out", "--save", "x.rrd", "--bogus", "1"], ["--bogus", "lerobot-sbr inspect --help"]),
        (["out", "--viewer.type=save"], ["--save", "needs a file name"]),
        (["out", "--config_path"], ["--config_path needs a file"]),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path, monkeypatch, args, words):
    monkeypatch.chdir(tmp_path)
    result = run_cli(["inspect", *args])
    assert result.rc == 2, (result.out, result.err)
    lines = [line for line in result.err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("lerobot-sbr inspect: error:"), result.err
    assert "Traceback" not in result.err
    missing = [w for w in words if w.lower() not in result.err.lower()]
    assert not missing, f"{missing} not in: {result.err}"


def test_bad_config_file_is_one_line(tmp_path):
    path = tmp_path / "inspect.json"
    path.write_text('{"dataset": {"path": "out"}, "episodes": {"sampel": 3}}')
    result = run_cli(["inspect", "--config_path", path])
    assert result.rc == 2 and "unknown key 'episodes.sampel'" in result.err
    assert "lerobot-sbr inspect --help" in result.err and "Traceback" not in result.err
    path.write_text('{"camera": {"max_size": "big"}}')
    result = run_cli(["inspect", "--config_path", path])
    assert result.rc == 2 and "'camera.max_size' must be an integer" in result.err


def test_help_lists_the_groups_and_the_old_spellings():
    result = run_cli(["inspect", "--help"])
    assert result.rc == 0
    for key in (
        "--episodes.sample",
        "--camera.max_size",
        "--viewer.type",
        "--config_path",
        "--save FILE.rrd",
    ):
        assert key in result.out, key


def _table(episodes: int, experts: int, retrieved: set[int]):
    """``episodes`` episodes of 3 frames: the first ``experts`` expert, frames of ``retrieved`` retrieved."""
    n = 3 * episodes
    episode = np.repeat(np.arange(episodes), 3)
    imperfect = np.flatnonzero(episode >= experts)
    step = np.where(np.isin(episode[imperfect], list(retrieved)), 0, -1)
    arrays = {
        "latents": np.zeros((n, 2), np.float32),
        "source": np.zeros(n, np.int8),
        "episode_index": episode,
        "frame_index": np.tile(np.arange(3), episodes),
        "is_expert": episode < experts,
        "imperfect_rows": imperfect,
        "f_values": np.full((1, len(imperfect)), 0.5, np.float32),
        "step": step,
        "weight": (step >= 0).astype(np.float32),
        "expert_like": np.zeros(len(imperfect), bool),
        "delta": np.float64(0.9),
    }
    return frame_table(arrays, {"parameters": {}})


def test_default_selection_keeps_experts_and_retrieved_and_samples_the_rest():
    table = _table(episodes=40, experts=3, retrieved={10, 20})
    selection = default_selection(table, sample=5, seed=0)
    chosen = {e for _, e in selection.chosen}
    assert {0, 1, 2, 10, 20} <= chosen and len(chosen) == 10
    assert selection.left_out == 30 and selection.left_out_frames == 90 and selection.sample == 5
    assert default_selection(table, sample=5, seed=0) == selection  # seeded: the same every run
    others = [
        chosen - {0, 1, 2, 10, 20}
        for chosen in ({e for _, e in default_selection(table, 5, s).chosen} for s in range(4))
    ]
    assert len({frozenset(o) for o in others}) > 1  # the seed changes the draw
    everything = select_episodes("all", 5, 0, table, {MAIN_SOURCE: ""})
    assert everything == EpisodeSelection(table.episodes()) and everything.left_out == 0
    named = select_episodes("4,10", 5, 0, table, {MAIN_SOURCE: ""})
    assert named.chosen == [(MAIN_SOURCE, 4), (MAIN_SOURCE, 10)] and named.left_out == 0
    small = default_selection(_table(episodes=6, experts=2, retrieved={3}), sample=5, seed=0)
    assert len(small.chosen) == 6 and small.left_out == 0
    with pytest.raises(SBRError, match="names"):
        select_episodes("99", 5, 0, table, {MAIN_SOURCE: ""})


def test_frames_are_downscaled_to_the_longest_side():
    assert scaled_size(480, 640, 256) == (192, 256)
    assert scaled_size(640, 480, 256) == (256, 192)
    assert scaled_size(32, 32, 256) == (32, 32)  # never enlarged
    assert scaled_size(480, 640, None) == (480, 640)
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    small = downscale(frame, 256)
    assert small.shape == (192, 256, 3) and small.dtype == np.uint8
    # An area filter: each pixel is about the mean of the 2.5x2.5 block it covers.
    assert abs(float(small.mean()) - float(frame.mean())) < 1.0
    assert downscale(frame, None) is frame


def test_summary_names_what_was_left_out_and_the_flags_that_bring_it_back(tmp_path):
    result = InspectResult(
        tmp_path,
        [],
        0,
        0,
        "Saved x.rrd",
        0.0,
        selection=EpisodeSelection([], left_out=80, left_out_frames=28000, sample=5),
        frame_sizes={"observation.images.top": ((480, 640), (192, 256))},
    )
    text = "\n".join(result.lines())
    assert "Left out 80 episode(s) (28000 frames)" in text and "--episodes all" in text
    assert "--episodes.sample N" in text
    assert "top 640x480 -> 256x192" in text and "--camera.max_size=null" in text
    plain = InspectResult(tmp_path, [], 0, 0, "Saved x.rrd", 0.0, selection=EpisodeSelection([]))
    assert "Left out" not in "\n".join(plain.lines()) and "downscaled" not in "\n".join(plain.lines())
