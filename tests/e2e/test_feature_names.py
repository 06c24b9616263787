"""A dataset whose state, action and camera go by other names (issue 29, item 2): stopped with the mapping to
give, then retrieved with that one mapping and no hand edits; the output holds LeRobot's names, reads back
in ``LeRobotDataset`` and trains ``act_sbr``; a camera the search cannot use is named in the summary.

The dataset is written with LeRobot's own writer (``LeRobotDataset.create``/``add_frame``) under the other
names: LeRobot's ``dataset_tools.modify_features`` renames a parquet feature only by adding a copy and
removing the original, and cannot rename a video feature at all.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import FAST_ARGS, Toy, run_cli, tree_hashes, write_dataset
from train_cli import TINY_ACT, lerobot_train, model_dir, output

from lerobot_sbr.constants import SOURCE_EPISODE_KEY, SOURCE_FRAME_KEY
from lerobot_sbr.retrieve.next_command import OFFLINE_FLAG, imagenet_weights_cached
from lerobot_sbr.sim.toy_reach import TASK, ToyReachConfig, episode_arrays, generate_episode, toy_features

REPO_ID = "lab/other_names"
# The toy dataset's feature -> the name this dataset stores it under.
STORED_AS = {
    "observation.state": "observation.joint_positions",
    "action": "actions",
    "observation.images.top": "observation.images.head_cam",
}
OUTPUT_CAMERA = "observation.images.cam_high"
UNUSED_CAMERA = "observation.wrist_rgb"  # a video outside observation.images.*: the search cannot read it
MAPPING = (
    "--dataset.feature_map=[observation.joint_positions=observation.state,actions=action,"
    f"observation.images.head_cam={OUTPUT_CAMERA}]"
)
KINDS = ["expert"] * 3 + ["noisy", "random", "recovery", "wrong_goal", "failed_grasp", "noisy", "recovery"]


@pytest.fixture(scope="module")
def other_names(tmp_path_factory) -> Toy:
    """10 toy-reach episodes (experts 0-2) with a 32x32 camera, written under :data:`STORED_AS`'s names,
    plus a second video :data:`UNUSED_CAMERA` (the same frames, flipped)."""
    rng = np.random.default_rng(5)
    config = ToyReachConfig(episode_length=30, image_size=32)
    features = {STORED_AS.get(k, k): v for k, v in toy_features(32).items()}
    features[UNUSED_CAMERA] = dict(toy_features(32)["observation.images.top"])
    episodes = []
    for kind in KINDS:
        arrays = {
            STORED_AS.get(k, k): v for k, v in episode_arrays(generate_episode(kind, rng, config)).items()
        }
        arrays[UNUSED_CAMERA] = np.ascontiguousarray(arrays[STORED_AS["observation.images.top"]][:, ::-1])
        episodes.append((TASK, arrays))
    root = write_dataset(tmp_path_factory.mktemp("other_names") / "data", REPO_ID, features, episodes)
    return Toy(REPO_ID, root, tree_hashes(root))


def _retrieve(source: Toy, out: Path, cache: Path, *extra: str):
    return run_cli(
        ["retrieve", *source.args(), "--expert-episodes", "0-2", "--delta", "0.9", "--output-root", out]
        + ["--image-features", "scratch", "--cache-dir", cache, *FAST_ARGS, *extra]
    )


def test_other_names_stop_with_the_mapping_to_give(other_names, tmp_path):
    result = _retrieve(other_names, tmp_path / "out", tmp_path / "cache")
    assert result.rc == 2, result.err
    lines = [line for line in result.err.strip().splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in result.err, result.err
    assert "no 'observation.state' feature" in lines[0]
    assert "--dataset.feature_map=[observation.joint_positions=observation.state]" in lines[0]
    assert not (tmp_path / "out").exists()
    assert tree_hashes(other_names.root) == other_names.hashes


def test_a_mapped_name_that_no_dataset_has_is_refused(other_names, tmp_path):
    typo = MAPPING.replace("actions=action", "actions=action,observation.joint_pos=observation.velocity")
    result = _retrieve(other_names, tmp_path / "out", tmp_path / "cache", typo)
    assert result.rc == 2 and "['observation.joint_pos'], which no dataset of this run has" in result.err
    assert "Traceback" not in result.err


@pytest.fixture(scope="module")
def mapped_run(other_names, tmp_path_factory) -> tuple[Path, dict, str]:
    out = tmp_path_factory.mktemp("mapped") / "out"
    result = _retrieve(other_names, out, tmp_path_factory.mktemp("cache"), MAPPING, "--output.policy=act_sbr")
    assert result.rc == 0, result.err[-5000:]
    return out, json.loads((out / "sbr_report.json").read_text()), result.out


def test_one_mapping_retrieves_with_lerobot_names(other_names, mapped_run):
    from lerobot.datasets import LeRobotDataset

    out, report, summary = mapped_run
    assert report["image_features"]["cameras"] == [OUTPUT_CAMERA]
    assert report["state_blocks"] == {"observation.state": 3, "observation.environment_state": 4}
    assert report["sources"][0]["feature_map"] == {
        "observation.state": "observation.joint_positions",
        "action": "actions",
        OUTPUT_CAMERA: "observation.images.head_cam",
    }
    # The camera the search cannot use is named, with why, in the summary and the report; never dropped.
    assert f"Cameras not used by the search (used: {OUTPUT_CAMERA}): {UNUSED_CAMERA}" in summary
    assert UNUSED_CAMERA in report["image_features"]["not_used"]
    assert f"--dataset.feature_map=[{UNUSED_CAMERA}=observation.images.NAME]" in summary  # how to use it
    # Fitted to act_sbr: 99 context frames after each segment, and the Next: command for it, with the
    # offline flag where its ImageNet backbone would be downloaded.
    assert (report["parameters"]["context_before"], report["parameters"]["context_after"]) == (0, 99)
    lines = summary.splitlines()
    next_line = next(i for i, line in enumerate(lines) if line.startswith("Next: lerobot-train"))
    assert "--policy.type=act_sbr" in lines[next_line]
    assert (OFFLINE_FLAG in " ".join(lines[next_line + 1 : next_line + 2])) == (not imagenet_weights_cached())
    written = LeRobotDataset("lab/other_names_sbr", root=out)
    assert set(STORED_AS.values()).isdisjoint(written.meta.features)
    for key in ("observation.state", "action", OUTPUT_CAMERA, UNUSED_CAMERA):
        assert key in written.meta.features, key
    assert written.meta.features["observation.state"]["names"] == ["hand_x", "hand_y", "gripper"]
    source = LeRobotDataset(REPO_ID, root=other_names.root)
    segment = next(s for s in report["segments"])
    first = written.meta.episodes[segment["output_episode"]]["dataset_from_index"]
    for offset in (0, 1):
        a = written[first + offset]
        episode, frame = int(a[SOURCE_EPISODE_KEY]), int(a[SOURCE_FRAME_KEY])
        b = source[source.meta.episodes[episode]["dataset_from_index"] + frame]
        np.testing.assert_allclose(a["observation.state"].numpy(), b["observation.joint_positions"].numpy())
        np.testing.assert_allclose(a["action"].numpy(), b["actions"].numpy())
        np.testing.assert_allclose(
            a[OUTPUT_CAMERA].numpy(), b["observation.images.head_cam"].numpy(), atol=1e-6
        )
        np.testing.assert_allclose(a[UNUSED_CAMERA].numpy(), b[UNUSED_CAMERA].numpy(), atol=1e-6)
    assert tree_hashes(other_names.root) == other_names.hashes


def test_a_camera_mapped_into_observation_images_is_used(other_names, tmp_path):
    """``observation.wrist_rgb`` mapped to ``observation.images.wrist`` is a camera of the search (issue 29,
    item 2): its frames are read from its own key, its features go into the state under the mapped name, and
    the output holds it under that name with the source's frames."""
    from lerobot.datasets import LeRobotDataset

    out, cache = tmp_path / "out", tmp_path / "cache"
    wrist = "observation.images.wrist"
    mapping = MAPPING.replace("]", f",{UNUSED_CAMERA}={wrist}]")
    result = _retrieve(other_names, out, cache, mapping)
    assert result.rc == 0, result.err[-5000:]
    report = json.loads((out / "sbr_report.json").read_text())
    assert report["image_features"]["cameras"] == [OUTPUT_CAMERA, wrist]
    assert not report["image_features"].get("not_used") and "Cameras not used" not in result.out
    assert report["sources"][0]["feature_map"][wrist] == UNUSED_CAMERA
    # Each camera's frames were decoded from the source's own key (the feature cache records it).
    cached = {json.loads(p.read_text()).get("fields", {}).get("camera") for p in cache.rglob("*.json")}
    assert {"observation.images.head_cam", UNUSED_CAMERA} <= cached, cached
    written = LeRobotDataset("lab/other_names_sbr", root=out)
    assert wrist in written.meta.features and UNUSED_CAMERA not in written.meta.features
    source = LeRobotDataset(REPO_ID, root=other_names.root)
    segment = report["segments"][0]
    a = written[written.meta.episodes[segment["output_episode"]]["dataset_from_index"]]
    b = source[
        source.meta.episodes[int(a[SOURCE_EPISODE_KEY])]["dataset_from_index"] + int(a[SOURCE_FRAME_KEY])
    ]
    np.testing.assert_allclose(a[wrist].numpy(), b[UNUSED_CAMERA].numpy(), atol=1e-6)
    assert not np.allclose(a[wrist].numpy(), b["observation.images.head_cam"].numpy(), atol=1e-3)
    assert tree_hashes(other_names.root) == other_names.hashes
    # inspect logs both cameras under the output's names, decoded from the source's own keys.
    from rerun.experimental import RrdReader

    rrd = tmp_path / "mapped.rrd"
    assert run_cli(["inspect", out, "--save", rrd, "--episodes", "all"]).rc == 0
    entities = {chunk.entity_path for chunk in RrdReader(rrd).store().stream()}
    assert {"/camera/cam_high", "/camera/wrist"} <= entities, sorted(entities)


@pytest.mark.slow  # two CPU steps of act_sbr through lerobot-train, about 30 s
def test_the_renamed_output_trains_act_sbr(mapped_run, tmp_path):
    out, _, _ = mapped_run
    run_dir = tmp_path / "act"
    proc = lerobot_train(
        [
            "--dataset.repo_id=lab/other_names_sbr",
            f"--dataset.root={out}",
            "--policy.type=act_sbr",
            "--policy.device=cpu",
            "--policy.push_to_hub=false",
            "--policy.pretrained_backbone_weights=null",
            "--policy.chunk_size=10",
            "--policy.n_action_steps=10",
            *TINY_ACT,
            "--batch_size=4",
            "--steps=2",
            "--save_freq=2",
            f"--output_dir={run_dir}",
        ],
        cwd=tmp_path,
    )
    assert proc.returncode == 0, output(proc)
    config = json.loads((model_dir(run_dir, 2) / "config.json").read_text())
    assert set(config["input_features"]) == {
        "observation.state",
        "observation.environment_state",
        OUTPUT_CAMERA,
        UNUSED_CAMERA,
    }
    assert set(config["output_features"]) == {"action"}


def test_inspect_reads_the_renamed_sources(mapped_run, tmp_path):
    """inspect opens the source under its own names (the report's ``feature_map``), so its states, actions
    and camera frames are logged as the output names them."""
    out, _, _ = mapped_run
    rrd = tmp_path / "mapped.rrd"
    result = run_cli(["inspect", out, "--save", rrd, "--episodes", "all"])
    assert result.rc == 0, result.err[-3000:]
    assert rrd.stat().st_size > 0
