"""Missing or damaged data and video files: all named in one message, and left out with --exclude-episodes."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from conftest import FAST_ARGS, Toy, tree_hashes
from test_hostile_inputs import assert_one_message

from lerobot_sbr.datasets import integrity
from lerobot_sbr.sim.toy_reach import ToyReachConfig, write_toy_reach_dataset

VIDEO = "videos/observation.images.top/chunk-000/file-{:03d}.mp4"
DATA = "data/chunk-000/file-{:03d}.parquet"
EXPERTS = ["--expert-episodes", "0-2"]


@pytest.fixture(scope="module")
def one_file_per_episode(tmp_path_factory) -> Toy:
    """Toy-reach with a camera, 8 episodes of 20 frames, each in its own data and video file (as a
    converted v2.1 dataset has them), so a lost file loses one episode."""
    from lerobot.datasets import LeRobotDataset

    create = LeRobotDataset.create.__func__

    def tiny_files(cls, *args, **kwargs):
        return create(cls, *args, **{**kwargs, "video_files_size_in_mb": 1e-9, "data_files_size_in_mb": 1e-9})

    config = ToyReachConfig(n_expert=3, n_imperfect=5, episode_length=20, image_size=32)
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(LeRobotDataset, "create", classmethod(tiny_files))
        root = write_toy_reach_dataset(tmp_path_factory.mktemp("per_episode") / "toy", config)
    assert (root / VIDEO.format(7)).exists() and (root / DATA.format(7)).exists()
    return Toy("lerobot_sbr/toy_reach", root, tree_hashes(root))


@pytest.fixture
def broken(one_file_per_episode, tmp_path) -> Toy:
    """A copy that lost the videos of episodes 5 and 6 and the data of episode 7, and whose video of
    episode 4 was cut short."""
    root = tmp_path / "toy"
    shutil.copytree(one_file_per_episode.root, root)
    (root / VIDEO.format(5)).unlink()
    (root / VIDEO.format(6)).unlink()
    (root / DATA.format(7)).unlink()
    video = root / VIDEO.format(4)
    video.write_bytes(video.read_bytes()[: video.stat().st_size // 2])
    return Toy(one_file_per_episode.repo_id, root, tree_hashes(root))


def _retrieve(cli, source: Toy, tmp_path: Path, *extra: str):
    args = ["retrieve", *source.args(), *EXPERTS, *FAST_ARGS, "--image-features", "scratch"]
    args += ["--cache-dir", tmp_path / "cache", "--output-root", tmp_path / "out", *extra]
    return cli(args)


def test_every_missing_or_damaged_file_is_named_at_once(cli, broken, tmp_path):
    result = _retrieve(cli, broken, tmp_path)
    files = [VIDEO.format(4), VIDEO.format(5), VIDEO.format(6), DATA.format(7)]
    assert_one_message(result, "4 files", *files, "is missing", "is corrupt", "episodes 4-7 (4 of 8)")
    assert (
        f"{VIDEO.format(4)} is corrupt (truncated" in result.err
        and f"{DATA.format(7)} is missing" in result.err
    )
    assert "--exclude-episodes 4-7" in result.err
    assert "offline" not in result.err.lower()
    assert tree_hashes(broken.root) == broken.hashes  # nothing repaired or written in place


def test_the_list_is_cut_with_a_count(cli, broken, tmp_path, monkeypatch):
    monkeypatch.setattr(integrity, "MAX_LISTED_FILES", 2)
    result = _retrieve(cli, broken, tmp_path)
    assert_one_message(result, "4 files", DATA.format(7), VIDEO.format(4), "and 2 more")
    assert VIDEO.format(6) not in result.err


@pytest.mark.parametrize("flag", [["--exclude-episodes", "4-7"], ["--dataset.exclude_episodes=4-7"]])
def test_excluding_the_affected_episodes_runs(cli, broken, tmp_path, flag):
    result = _retrieve(cli, broken, tmp_path, *flag)
    assert result.rc == 0, result.err
    report = json.loads((tmp_path / "out" / "sbr_report.json").read_text())
    assert report["source"]["num_episodes"] == 4 and report["source"]["num_frames"] == 80
    assert report["source"]["exclude_episodes"] == "4-7"
    assert report["expert_episodes"] == [0, 1, 2] and report["imperfect_episodes"] == [3]
    assert tree_hashes(broken.root) == broken.hashes


def test_excluding_too_few_names_the_rest(cli, broken, tmp_path):
    result = _retrieve(cli, broken, tmp_path, "--exclude-episodes", "5-6")
    assert_one_message(result, "2 files", VIDEO.format(4), DATA.format(7), "--exclude-episodes 4,7")


def test_a_damaged_data_file_must_be_restored_or_moved(cli, one_file_per_episode, tmp_path):
    root = tmp_path / "toy"
    shutil.copytree(one_file_per_episode.root, root)
    data = root / DATA.format(6)
    data.write_bytes(data.read_bytes()[:100])
    source = Toy(one_file_per_episode.repo_id, root, {})
    result = _retrieve(cli, source, tmp_path)
    assert_one_message(result, "1 file", f"{DATA.format(6)} is corrupt (", "episode 6", "moved out of data/")


@pytest.mark.parametrize(
    ("text", "words"), [("9", ["episode(s) 9", "0-7"]), ("0-7", ["leaves no episode"]), ("x", ["x"])]
)
def test_bad_exclude_lists_name_the_problem(cli, one_file_per_episode, tmp_path, text, words):
    result = _retrieve(cli, one_file_per_episode, tmp_path, "--exclude-episodes", text)
    assert_one_message(result, "--exclude-episodes", *words)
