"""Camera features from real LeRobotDataset videos: shapes, frame order, the feature cache."""

from pathlib import Path

import numpy as np
import pytest
import torch
import torchvision

import lerobot_sbr.datasets.frame_loader as frame_loader
from lerobot_sbr.datasets.camera_features import (
    ImageFeatureOptions,
    cache_camera_shard,
    camera_features,
    episode_shard,
    merge_camera_shards,
)
from lerobot_sbr.datasets.reading import load_lerobot_dataset, read_source
from lerobot_sbr.errors import ParameterError, SBRError

EPISODES = 3
LENGTH = 12


def _frame(camera: int, episode: int, t: int) -> np.ndarray:
    """Brightness encodes the frame index; the camera is told apart by which channel carries it."""
    img = np.full((32, 32, 3), 30, dtype=np.uint8)
    img[..., camera] = 20 + 18 * t + 5 * episode
    return img


@pytest.fixture(scope="module")
def video_dataset(tmp_path_factory) -> Path:
    from lerobot.datasets import LeRobotDataset

    root = tmp_path_factory.mktemp("cams") / "two_cams"
    features = {
        "observation.state": {"dtype": "float32", "shape": (2,), "names": None},
        "action": {"dtype": "float32", "shape": (2,), "names": None},
        "observation.images.front": {
            "dtype": "video",
            "shape": (32, 32, 3),
            "names": ["height", "width", "channels"],
        },
        "observation.images.wrist": {
            "dtype": "video",
            "shape": (32, 32, 3),
            "names": ["height", "width", "channels"],
        },
    }
    ds = LeRobotDataset.create("test/two_cams", fps=10, features=features, root=root, use_videos=True)
    for ep in range(EPISODES):
        for t in range(LENGTH):
            ds.add_frame(
                {
                    "observation.state": np.array([ep, t], dtype=np.float32),
                    "action": np.zeros(2, dtype=np.float32),
                    "observation.images.front": _frame(0, ep, t),
                    "observation.images.wrist": _frame(1, ep, t),
                    "task": "t",
                }
            )
        ds.save_episode()
    ds.finalize()
    return root


def _source(root: Path):
    return read_source(load_lerobot_dataset("test/two_cams", root))


def test_scratch_frames_have_the_right_shape_in_frame_order(video_dataset, tmp_path):
    opts = ImageFeatureOptions(
        kind="scratch", scratch_size=8, cache_dir=str(tmp_path / "cache"), progress=False
    )
    features = camera_features(_source(video_dataset), opts)
    kind, arrays = features.kind, features.blocks
    assert kind == "scratch" and list(arrays) == ["observation.images.front", "observation.images.wrist"]
    for channel, key in enumerate(arrays):
        frames = arrays[key]
        assert frames.shape == (EPISODES * LENGTH, 3, 8, 8) and frames.dtype == np.uint8
        brightness = frames[:, channel].reshape(len(frames), -1).mean(axis=1)
        expected = np.array([20 + 18 * t + 5 * ep for ep in range(EPISODES) for t in range(LENGTH)], float)
        # Lossy AV1 at 32x32: values within a few grey levels, and strictly in frame order within an episode.
        assert np.abs(brightness - expected).max() < 12
        for ep in range(EPISODES):
            assert np.all(np.diff(brightness[ep * LENGTH : (ep + 1) * LENGTH]) > 0)


def test_pretrained_features_and_cameras_subset(video_dataset, tmp_path):
    torch.manual_seed(0)
    net = torchvision.models.resnet18(weights=None)
    weights = tmp_path / "r3m.bin"
    torch.save({f"convnet.{k}": v for k, v in net.state_dict().items() if not k.startswith("fc.")}, weights)
    opts = ImageFeatureOptions(
        kind="r3m18",
        r3m_weights=str(weights),
        cameras=["wrist"],
        cache_dir=str(tmp_path / "cache"),
        progress=False,
    )
    arrays = camera_features(_source(video_dataset), opts).blocks
    assert list(arrays) == ["observation.images.wrist"]
    feats = arrays["observation.images.wrist"]
    assert feats.shape == (EPISODES * LENGTH, 512) and feats.dtype == np.float32
    assert np.isfinite(feats).all() and feats.std(axis=0).max() > 0
    with pytest.raises(ParameterError, match="names .side., which is not a camera"):
        camera_features(_source(video_dataset), ImageFeatureOptions(kind="scratch", cameras=["side"]))


def test_cache_hit_decodes_nothing(video_dataset, tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    first_opts = ImageFeatureOptions(kind="scratch", scratch_size=8, cache_dir=str(cache), progress=False)
    first_run = camera_features(_source(video_dataset), first_opts)
    first = first_run.blocks
    assert first_run.stats["cache_misses"] == 2
    assert sorted(first_run.stats) == ["cache_misses", "decode_s", "decode_wait_s", "encode_s", "frames"]
    assert first_run.stats["frames"] == 2 * EPISODES * LENGTH

    def no_decode(*args, **kwargs):
        raise AssertionError("a warm cache must not decode any video")

    monkeypatch.setattr(frame_loader, "decode_chunk", no_decode)
    second_opts = ImageFeatureOptions(kind="scratch", scratch_size=8, cache_dir=str(cache), progress=False)
    second_run = camera_features(_source(video_dataset), second_opts)
    second = second_run.blocks
    assert second_run.stats == {"cache_hits": 2}
    for key in first:
        np.testing.assert_array_equal(first[key], second[key])
    # Another resolution is another entry: it must decode.
    with pytest.raises(AssertionError, match="must not decode"):
        camera_features(
            _source(video_dataset),
            ImageFeatureOptions(kind="scratch", scratch_size=16, cache_dir=str(cache), progress=False),
        )


def test_corrupt_or_half_written_entries_are_rebuilt(video_dataset, tmp_path):
    cache = tmp_path / "cache"
    opts = ImageFeatureOptions(kind="scratch", scratch_size=8, cache_dir=str(cache), progress=False)
    good = camera_features(_source(video_dataset), opts).blocks
    data_files = sorted(cache.glob("*.npy"))
    assert len(data_files) == 2
    raw = bytearray(data_files[0].read_bytes())
    raw[-10] ^= 0xFF
    data_files[0].write_bytes(bytes(raw))
    data_files[1].with_suffix(".json").unlink()  # as if killed between writing the data and its sidecar
    opts = ImageFeatureOptions(kind="scratch", scratch_size=8, cache_dir=str(cache), progress=False)
    rebuilt_run = camera_features(_source(video_dataset), opts)
    rebuilt = rebuilt_run.blocks
    assert rebuilt_run.stats["cache_misses"] == 2
    for key in good:
        np.testing.assert_array_equal(good[key], rebuilt[key])
    opts = ImageFeatureOptions(kind="scratch", scratch_size=8, cache_dir=str(cache), progress=False)
    warm = camera_features(_source(video_dataset), opts)
    assert warm.stats == {"cache_hits": 2}


def test_kind_none_has_no_blocks(video_dataset):
    features = camera_features(_source(video_dataset), ImageFeatureOptions(kind="none"))
    assert (features.kind, features.blocks, features.stats) == ("none", {}, {})


def test_decode_workers_give_the_same_blocks(video_dataset, tmp_path):
    """Frames decoded in DataLoader worker processes arrive in order and encode to the same features."""
    blocks = []
    for workers in (0, 2):
        opts = ImageFeatureOptions(
            kind="scratch", scratch_size=8, cache_dir=str(tmp_path / f"w{workers}"), decode_workers=workers
        )
        opts.progress = False
        blocks.append(camera_features(_source(video_dataset), opts).blocks)
    for key in blocks[0]:
        np.testing.assert_array_equal(blocks[0][key], blocks[1][key])


@pytest.mark.parametrize("world", [1, 2, 3, 5])
def test_episode_shards_cover_the_rows_in_order(video_dataset, world):
    source = _source(video_dataset)
    shards = [episode_shard(source, rank, world) for rank in range(world)]
    assert [ep for shard in shards for ep in shard] == list(source.episodes)


def test_shards_merge_into_the_single_process_entry(video_dataset, tmp_path):
    """Two processes' shard entries, merged, are the entry one process writes; the shards are then gone."""
    source = _source(video_dataset)
    whole = camera_features(
        source, ImageFeatureOptions(kind="scratch", scratch_size=8, cache_dir=str(tmp_path / "one"))
    ).blocks
    opts = ImageFeatureOptions(
        kind="scratch", scratch_size=8, cache_dir=str(tmp_path / "two"), progress=False
    )
    for rank in range(2):
        cache_camera_shard(source, opts, rank, 2)
    assert len(list((tmp_path / "two").glob("*.npy"))) == 2 * 2
    merge_camera_shards(source, opts, 2)
    assert len(list((tmp_path / "two").glob("*.npy"))) == 2
    merged = camera_features(source, opts)
    assert merged.stats == {"cache_hits": 2}
    for key in whole:
        np.testing.assert_array_equal(whole[key], merged.blocks[key])


def test_a_missing_shard_is_reported(video_dataset, tmp_path):
    source = _source(video_dataset)
    opts = ImageFeatureOptions(kind="scratch", scratch_size=8, cache_dir=str(tmp_path / "c"), progress=False)
    cache_camera_shard(source, opts, 0, 2)
    with pytest.raises(SBRError, match="a process failed"):
        merge_camera_shards(source, opts, 2)
    assert not camera_features(source, opts).stats.get("cache_hits")
