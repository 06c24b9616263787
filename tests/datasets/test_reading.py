"""Dataset checks of reading.py that need no real dataset: format version, matching expert features."""

import json
from pathlib import Path
from types import SimpleNamespace

import pytest

from lerobot_sbr.datasets.reading import check_same_features, load_lerobot_dataset
from lerobot_sbr.errors import SBRError

CAMERA = "observation.images.top"


def _features(**changes) -> dict:
    video_info = {"video.height": 32, "video.width": 32, "video.codec": "av1", "video.crf": 30}
    features = {
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "observation.state": {"dtype": "float32", "shape": [2], "names": ["x", "y"]},
        "action": {"dtype": "float32", "shape": [2], "names": ["x", "y"]},
        CAMERA: {"dtype": "video", "shape": [32, 32, 3], "names": None, "info": video_info},
    }
    for key, entry in changes.items():
        features[key.replace("__", ".")] = entry
    return features


def _dataset(features: dict, fps: int = 10) -> SimpleNamespace:
    return SimpleNamespace(meta=SimpleNamespace(features=features, fps=fps))


def test_same_features_pass_whatever_the_video_encoder_settings():
    other_crf = _features()
    other_crf[CAMERA]["info"]["video.crf"] = 20
    other_crf["timestamp"]["names"] = ["t"]  # a column every dataset has: not compared
    check_same_features(_dataset(_features()), _dataset(other_crf))


def test_features_that_differ_are_named():
    renamed = _features(observation__state={"dtype": "float32", "shape": [2], "names": ["y", "x"]})
    with pytest.raises(SBRError, match=r"different \['observation.state \(names\)'\]"):
        check_same_features(_dataset(_features()), _dataset(renamed))
    no_camera = _features()
    del no_camera[CAMERA]
    with pytest.raises(SBRError, match=rf"only in main \['{CAMERA}'\].*same robot and cameras"):
        check_same_features(_dataset(_features()), _dataset(no_camera))
    with pytest.raises(SBRError, match="20 fps and the main one at 10 fps"):
        check_same_features(_dataset(_features()), _dataset(_features(), fps=20))


def test_codebase_version_messages(tmp_path: Path):
    with pytest.raises(SBRError, match=r"info.json is missing.*--root"):
        load_lerobot_dataset("test/x", tmp_path)
    (tmp_path / "meta").mkdir()
    (tmp_path / "meta" / "info.json").write_text(json.dumps({"codebase_version": "v2.1"}))
    with pytest.raises(SBRError, match=r"v2.1; lerobot-sbr reads format v3 only.*convert_dataset_v21_to_v30"):
        load_lerobot_dataset("test/x", tmp_path)
