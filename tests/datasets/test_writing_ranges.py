"""The retrieval output written as ranges of the source videos: frame-exact decoding, delta timestamps and
padding at segment ends, LeRobot's dataset_tools on the output, stats, and the re-encoding path."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

import lerobot_sbr.datasets.camera_frames as camera_frames
import lerobot_sbr.datasets.writing as writing
from lerobot_sbr.constants import SOURCE_EPISODE_KEY, SOURCE_FRAME_KEY, STEP_KEY, WEIGHT_KEY
from lerobot_sbr.datasets.reading import load_lerobot_dataset, read_source
from lerobot_sbr.datasets.writing import OutputEpisode, write_dataset

FPS = 10
EPISODES = 4
LENGTH = 20
CAMERAS = ("observation.images.front", "observation.images.wrist")
REPO = "test/ranges_src"
# (source episode, first frame, last frame, kind): experts out of file order, then segments, two of them
# overlapping (each copy of a source file holds increasing, non-overlapping ranges).
LAYOUT = [
    (2, 0, LENGTH - 1, "expert"),
    (0, 0, LENGTH - 1, "expert"),
    (1, 3, 12, "retrieved"),
    (1, 8, 15, "retrieved"),
    (3, 0, 7, "retrieved"),
    (3, 10, LENGTH - 1, "retrieved"),
]


def _frame(camera: int, episode: int, t: int) -> np.ndarray:
    """Brightness encodes (episode, frame); the camera is told apart by the channel that carries it."""
    img = np.full((32, 32, 3), 30, dtype=np.uint8)
    img[..., camera] = 20 + 9 * t + 12 * episode
    img[: 4 + t % 8, :4] = 200  # a small moving square, so that neighbouring frames differ in shape too
    return img


@pytest.fixture(scope="module")
def source_root(tmp_path_factory) -> Path:
    from lerobot.datasets import LeRobotDataset

    root = tmp_path_factory.mktemp("ranges") / "src"
    video = {"dtype": "video", "shape": (32, 32, 3), "names": ["height", "width", "channels"]}
    features = {
        "observation.state": {"dtype": "float32", "shape": (2,), "names": None},
        "action": {"dtype": "float32", "shape": (2,), "names": None},
        **{key: dict(video) for key in CAMERAS},
    }
    ds = LeRobotDataset.create(REPO, fps=FPS, features=features, root=root, use_videos=True)
    for ep in range(EPISODES):
        for t in range(LENGTH):
            frame = {
                "observation.state": np.array([ep, t], dtype=np.float32),
                "action": np.array([ep, 100 + t], dtype=np.float32),
                "task": "reach" if ep % 2 == 0 else "push",
            }
            frame.update({key: _frame(c, ep, t) for c, key in enumerate(CAMERAS)})
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    return root


@pytest.fixture(scope="module")
def source(source_root):
    return read_source(load_lerobot_dataset(REPO, source_root))


def _episodes(source) -> list[OutputEpisode]:
    out = []
    for step, (ep, start, end, kind) in enumerate(LAYOUT):
        n = end - start + 1
        steps = np.full(n, -1 if kind == "expert" else step, np.int64)
        weights = np.linspace(1.0, 0.5, n).astype(np.float32)
        out.append(OutputEpisode(source, "main", ep, start, end, steps, weights, kind))
    return out


def _write(source, root: Path, **kwargs):
    write_dataset("test/ranges_out", root, _episodes(source), source, progress=False, **kwargs)
    from lerobot.datasets import LeRobotDataset

    return LeRobotDataset("test/ranges_out", root=root)


@pytest.fixture(scope="module")
def output(source, tmp_path_factory):
    return _write(source, tmp_path_factory.mktemp("out") / "ranges")


def _source_item(source, ep: int, frame: int) -> dict:
    return source.dataset[source.row_of_episode_start[ep] + frame]


def test_every_output_frame_decodes_to_the_source_frame(output, source):
    assert output.num_episodes == len(LAYOUT)
    assert output.num_frames == sum(end - start + 1 for _, start, end, _ in LAYOUT)
    row = 0
    for out_ep, (ep, start, end, _) in enumerate(LAYOUT):
        for t in range(start, end + 1):
            item, src = output[row], _source_item(source, ep, t)
            for key in CAMERAS:
                assert torch.equal(item[key], src[key]), (out_ep, t, key)
            assert torch.equal(item["observation.state"], src["observation.state"])
            assert torch.equal(item["action"], src["action"])
            assert item["task"] == src["task"]
            assert int(item["episode_index"]) == out_ep and int(item["frame_index"]) == t - start
            assert int(item[SOURCE_EPISODE_KEY]) == ep and int(item[SOURCE_FRAME_KEY]) == t
            assert item["timestamp"].item() == pytest.approx((t - start) / FPS, abs=1e-5)
            row += 1


def test_sbr_columns_are_the_episode_labels(output, source):
    hf = output.hf_dataset.with_format("numpy")
    for out_ep, episode in enumerate(_episodes(source)):
        rows = hf[
            output.meta.episodes[out_ep]["dataset_from_index"] : output.meta.episodes[out_ep][
                "dataset_to_index"
            ]
        ]
        np.testing.assert_array_equal(np.asarray(rows[STEP_KEY]).reshape(-1), episode.steps)
        np.testing.assert_allclose(np.asarray(rows[WEIGHT_KEY]).reshape(-1), episode.weights)


def test_videos_are_links_of_the_source_files_and_nothing_is_decoded(source, tmp_path, monkeypatch):
    import lerobot.datasets.video_utils as video_utils

    def no_decode(*args, **kwargs):
        raise AssertionError("the range path decoded a frame")

    monkeypatch.setattr(video_utils, "decode_video_frames", no_decode)
    monkeypatch.setattr(camera_frames, "decode_episode_frames", no_decode)
    monkeypatch.setattr(writing, "decode_episode_frames", no_decode)
    root = tmp_path / "out"
    write_dataset("test/ranges_out", root, _episodes(source), source, progress=False)
    src_files = {p.stat().st_ino for p in Path(source.root).glob("videos/**/*.mp4")}
    out_files = sorted(root.glob("videos/**/*.mp4"))
    assert out_files and all(p.stat().st_ino in src_files for p in out_files)
    # One source file per camera; episode 0 after episode 2 needs a second link, the segment overlapping
    # the one before it a third (each output file holds increasing, non-overlapping ranges).
    assert len(out_files) == 3 * len(CAMERAS)


def test_delta_timestamps_are_clamped_and_padded_at_segment_ends(source, output):
    from lerobot.datasets import LeRobotDataset

    deltas = {CAMERAS[0]: [-0.2, -0.1, 0.0], "action": [0.0, 0.1, 0.2, 0.3]}
    ds = LeRobotDataset("test/ranges_out", root=output.root, delta_timestamps=deltas)
    for out_ep, (ep, start, end, _) in enumerate(LAYOUT):
        first, last = (
            ds.meta.episodes[out_ep]["dataset_from_index"],
            ds.meta.episodes[out_ep]["dataset_to_index"] - 1,
        )
        head, tail = ds[first], ds[last]
        start_frame = _source_item(source, ep, start)[CAMERAS[0]]
        for i in range(3):  # frames before the segment are the segment's first frame, flagged as padding
            assert torch.equal(head[CAMERAS[0]][i], start_frame)
        assert head[f"{CAMERAS[0]}_is_pad"].tolist() == [True, True, False]
        assert tail["action_is_pad"].tolist() == [False, True, True, True]
        end_action = _source_item(source, ep, end)["action"]
        for i in range(4):  # never the source's frames past the segment end
            assert torch.equal(tail["action"][i], end_action)
        middle = ds[first + 2]
        for i, lag in enumerate((2, 1, 0)):
            assert torch.equal(middle[CAMERAS[0]][i], _source_item(source, ep, start + 2 - lag)[CAMERAS[0]])


def _closest_source_frame(frame: torch.Tensor, source, ep: int, key: str) -> int:
    diffs = [
        (frame.float() - _source_item(source, ep, t)[key].float()).abs().mean().item() for t in range(LENGTH)
    ]
    return int(np.argmin(diffs))


def test_delete_episodes_and_split_work_on_the_output(output, source, tmp_path):
    from lerobot.datasets.dataset_tools import delete_episodes, split_dataset

    kept = delete_episodes(output, [1, 3], output_dir=tmp_path / "deleted", repo_id="test/deleted")
    remaining = [LAYOUT[i] for i in (0, 2, 4, 5)]
    assert kept.num_episodes == 4 and kept.num_frames == sum(e - s + 1 for _, s, e, _ in remaining)
    splits = split_dataset(output, {"a": [0, 2, 3], "b": [1, 4, 5]}, output_dir=tmp_path / "split")
    assert splits["a"].num_episodes == 3 and splits["b"].num_episodes == 3
    for ds, layout in ((kept, remaining), (splits["b"], [LAYOUT[i] for i in (1, 4, 5)])):
        for out_ep, (ep, start, end, _) in enumerate(layout):
            lo = ds.meta.episodes[out_ep]["dataset_from_index"]
            for t in (start, (start + end) // 2, end):  # re-cut files are re-encoded: nearest source frame
                item = ds[lo + t - start]
                assert int(item[SOURCE_FRAME_KEY]) == t
                for key in CAMERAS:
                    assert _closest_source_frame(item[key], source, ep, key) == t


def test_stats_are_sorted_and_match_the_columns(output, source, tmp_path):
    text = (Path(output.root) / "meta" / "stats.json").read_text()
    stats = json.loads(text)
    assert list(stats) == sorted(stats) and all(list(v) == sorted(v) for v in stats.values())
    states = np.concatenate(
        [
            source.blocks[0][1][source.row_of_episode_start[ep] + s : source.row_of_episode_start[ep] + e + 1]
            for ep, s, e, _ in LAYOUT
        ]
    )
    np.testing.assert_allclose(stats["observation.state"]["mean"], states.mean(axis=0), rtol=1e-5)
    np.testing.assert_allclose(stats["observation.state"]["max"], states.max(axis=0))
    assert stats[WEIGHT_KEY]["count"] == [len(states)]
    for key in CAMERAS:
        assert np.asarray(stats[key]["mean"]).shape == (3, 1, 1)
    again = tmp_path / "again"
    write_dataset("test/ranges_out", again, _episodes(source), source, progress=False)
    assert (again / "meta" / "stats.json").read_text() == text


def test_reencode_path_decodes_in_chunks_and_keeps_the_frames(source, tmp_path, monkeypatch):
    sizes = []
    decode = writing.decode_episode_frames

    def recording(dataset, key, episode, rows):
        sizes.append(rows.stop - rows.start)
        return decode(dataset, key, episode, rows)

    monkeypatch.setattr(writing, "decode_episode_frames", recording)
    out = _write(source, tmp_path / "reencoded", reencode=True, chunk_frames=6)
    assert sizes and max(sizes) <= 6
    assert out.num_frames == sum(end - start + 1 for _, start, end, _ in LAYOUT)
    row = 0
    for ep, start, end, _ in LAYOUT:
        for t in range(start, end + 1):
            item = out[row]
            assert int(item[SOURCE_FRAME_KEY]) == t
            if t in (start, end):
                for key in CAMERAS:  # re-encoded (lossy): the nearest source frame is the right one
                    assert _closest_source_frame(item[key], source, ep, key) == t
            row += 1
    assert json.loads((tmp_path / "reencoded" / "meta" / "stats.json").read_text())
