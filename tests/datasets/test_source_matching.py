"""Matching another dataset's features to the main one's: names checked, --camera-map, --joint-map."""

from types import SimpleNamespace

import pytest

from lerobot_sbr.datasets.source_matching import (
    check_same_features,
    feature_renames,
    mapped_features,
    output_names,
    parse_name_map,
    renamed_keys,
)
from lerobot_sbr.errors import FeatureMismatchError, SBRError

CAMERA = "observation.images.top"


def _features(**changes) -> dict:
    video_info = {"video.height": 32, "video.width": 32, "video.codec": "av1", "video.crf": 30}
    features = {
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "observation.state": {"dtype": "float32", "shape": [2], "names": ["x", "y"]},
        "action": {"dtype": "float32", "shape": [2], "names": {"motors": ["x", "y"]}},
        CAMERA: {"dtype": "video", "shape": [32, 32, 3], "names": None, "info": video_info},
    }
    for key, entry in changes.items():
        features[key.replace("__", ".")] = entry
    return features


def _dataset(features: dict, fps: int = 10, repo_id: str = "lab/other") -> SimpleNamespace:
    return SimpleNamespace(meta=SimpleNamespace(features=features, fps=fps), repo_id=repo_id, root="/d")


def test_same_features_pass_whatever_the_video_encoder_settings():
    other_crf = _features()
    other_crf[CAMERA]["info"]["video.crf"] = 20
    other_crf["timestamp"]["names"] = ["t"]  # a column every dataset has: not compared
    check_same_features(_dataset(_features()), _dataset(other_crf))


def test_features_that_differ_are_named_with_the_dataset():
    renamed = _features(observation__state={"dtype": "float32", "shape": [2], "names": ["y", "x"]})
    with pytest.raises(
        FeatureMismatchError, match=r"lab/other.*different \['observation.state \(names\)'\].*a joint map"
    ) as joints:
        check_same_features(_dataset(_features()), _dataset(renamed), "prior dataset p1")
    assert joints.value.mapping == "joint_map"  # the command layer names its flag
    no_camera = _features()
    del no_camera[CAMERA]
    with pytest.raises(SBRError, match=rf"only in main \['{CAMERA}'\].*same robot and cameras"):
        check_same_features(_dataset(_features()), _dataset(no_camera))
    with pytest.raises(SBRError, match="20 fps and the main one at 10 fps"):
        check_same_features(_dataset(_features()), _dataset(_features(), fps=20))


def test_a_camera_named_otherwise_fails_with_a_hint_then_passes_with_the_map():
    other = _features()
    other["observation.images.wrist"] = other.pop(CAMERA)
    with pytest.raises(
        FeatureMismatchError, match=r"prior dataset p2 \['observation.images.wrist'\].*a camera map"
    ) as cameras:
        check_same_features(_dataset(_features()), _dataset(other), "prior dataset p2")
    assert cameras.value.mapping == "camera_map"
    check_same_features(_dataset(_features()), _dataset(other), camera_map={"wrist": "top"})
    renames = feature_renames({}, {"wrist": "top"})
    assert renamed_keys(other, renames, "prior") == {CAMERA: "observation.images.wrist"}
    key_map = renamed_keys(other, renames, "prior")
    check_same_features(_dataset(_features()), _dataset(other), key_map=key_map)


def test_features_of_any_name_are_renamed_into_the_output_names():
    other = _features()
    other["observation.joint_positions"] = other.pop("observation.state")
    other["actions"] = other.pop("action")
    renames = {"observation.joint_positions": "observation.state", "actions": "action"}
    key_map = renamed_keys(other, renames, "source dataset")
    assert key_map == {"observation.state": "observation.joint_positions", "action": "actions"}
    named = output_names(other, key_map, {})
    assert set(named) == {"observation.state", "action", CAMERA}  # timestamp, a default column, left out
    assert named["action"] == _features()["action"]
    with pytest.raises(SBRError, match="observation.state"):
        check_same_features(_dataset(_features()), _dataset(other), "prior dataset p1")
    check_same_features(_dataset(_features()), _dataset(other), key_map=key_map)


def test_renames_that_would_merge_two_features_are_refused():
    features = _features(observation__velocity={"dtype": "float32", "shape": [2], "names": None})
    with pytest.raises(SBRError, match="both renamed to observation.q"):
        renamed_keys(features, {"observation.velocity": "observation.q", "action": "observation.q"}, "d")
    with pytest.raises(SBRError, match="has both observation.velocity and observation.state"):
        renamed_keys(features, {"observation.velocity": "observation.state"}, "d")
    swap = {"observation.velocity": "observation.state", "observation.state": "observation.old_state"}
    assert renamed_keys(features, swap, "d") == {
        "observation.state": "observation.velocity",
        "observation.old_state": "observation.state",
    }
    with pytest.raises(SBRError, match="renames a column every LeRobotDataset has"):
        renamed_keys(features, {"timestamp": "observation.t"}, "d")
    with pytest.raises(SBRError, match="renamed to both"):
        feature_renames({"observation.images.wrist": "observation.images.a"}, {"wrist": "b"})


def test_joint_names_map_renames_in_lists_and_dicts_without_reordering():
    other = _features(
        observation__state={"dtype": "float32", "shape": [2], "names": ["j1", "j2"]},
        action={"dtype": "float32", "shape": [2], "names": {"motors": ["j1", "j2"]}},
    )
    joints = {"j1": "x", "j2": "y"}
    check_same_features(_dataset(_features()), _dataset(other), joint_map=joints)
    assert mapped_features(other, {}, joints)["action"]["names"] == {"motors": ["x", "y"]}
    swapped = {"j1": "y", "j2": "x"}  # a rename cannot reorder the columns: still a mismatch
    with pytest.raises(SBRError, match="observation.state"):
        check_same_features(_dataset(_features()), _dataset(other), joint_map=swapped)


@pytest.mark.parametrize("pairs", [["wrist"], ["=top"], ["a=b=c"], ["wrist= "]])
def test_bad_map_pairs_name_the_flag(pairs):
    with pytest.raises(SBRError, match=r"--camera-map takes OTHER=MAIN pairs"):
        parse_name_map(pairs, "--camera-map")


def test_map_pairs_parse_and_refuse_a_double_mapping():
    assert parse_name_map(["wrist=hand", " a = b "], "--camera-map") == {"wrist": "hand", "a": "b"}
    with pytest.raises(SBRError, match="maps 'a' twice"):
        parse_name_map(["a=b", "a=c"], "--joint-map")
