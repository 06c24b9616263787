"""The printed "Next:" command, and the offline flag beside it where the policy would download weights."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from lerobot_sbr.retrieve import next_command
from lerobot_sbr.retrieve.next_command import OFFLINE_FLAG, RESNET18_FILE, imagenet_weights_cached, next_lines


def _dataset(root: Path, camera: bool) -> Path:
    features = {"observation.state": {"dtype": "float32", "shape": [2]}}
    if camera:
        features["observation.images.top"] = {"dtype": "video", "shape": [32, 32, 3]}
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text(json.dumps({"features": features}))
    return root


@pytest.fixture
def torch_hub(tmp_path, monkeypatch) -> Path:
    """An empty torch hub cache of this test's own."""
    import torch

    folder = tmp_path / "torch_hub"
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(folder))
    return folder


@pytest.mark.parametrize("policy", ["act_sbr", "act", "diffusion_sbr"])
def test_camera_output_without_cached_weights_gets_the_offline_flag(tmp_path, torch_hub, policy):
    root = _dataset(tmp_path / "out", camera=True)
    lines = next_lines("user/x_sbr", root, policy)
    assert lines[0] == (
        f"Next: lerobot-train --dataset.repo_id=user/x_sbr --dataset.root={root} --policy.type={policy} "
        "--policy.push_to_hub=false"
    )
    assert len(lines) == 2 and OFFLINE_FLAG in lines[1] and policy in lines[1]


def test_no_flag_when_it_is_not_needed(tmp_path, torch_hub):
    cameras, plain = _dataset(tmp_path / "cam", camera=True), _dataset(tmp_path / "plain", camera=False)
    assert len(next_lines("user/x_sbr", plain, "act_sbr")) == 1  # no camera: no backbone to initialise
    assert len(next_lines("user/x_sbr", cameras, "baku_sbr")) == 1  # not an ImageNet backbone
    (torch_hub / "checkpoints").mkdir(parents=True)
    (torch_hub / "checkpoints" / RESNET18_FILE).write_bytes(b"weights")
    assert imagenet_weights_cached()
    assert len(next_lines("user/x_sbr", cameras, "act_sbr")) == 1  # the weights are there already


def test_unreadable_features_count_as_cameras(tmp_path, torch_hub):
    assert next_command.has_cameras(tmp_path / "nowhere")
    assert len(next_lines("user/x_sbr", tmp_path / "nowhere", "act_sbr")) == 2


@pytest.mark.slow
def test_the_summary_of_a_camera_run_names_the_default_policy_without_the_flag(main_run):
    # baku_sbr (output.policy's default) trains its ResNet-18 from scratch: nothing to download. The flag
    # for act_sbr's camera runs: tests/e2e/test_feature_names.py.
    lines = main_run.result.out.splitlines()
    next_line = next(i for i, line in enumerate(lines) if line.startswith("Next: lerobot-train"))
    assert "--policy.type=baku_sbr" in lines[next_line]
    assert OFFLINE_FLAG not in " ".join(lines[next_line:])
