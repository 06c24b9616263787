"""A retrieval output trains a stock LeRobot policy, and LeRobot's plugin discovery finds lerobot-sbr."""

from __future__ import annotations

import importlib.metadata
import json
import os
import subprocess
import sys

import pytest
from conftest import VENV_BIN

CAMERA = "observation.images.top"


@pytest.mark.slow
def test_lerobot_train_act_on_a_retrieval_output(main_run, tmp_path):
    train_dir = tmp_path / "train"
    cmd = [
        str(VENV_BIN / "lerobot-train"),
        "--policy.type=act",
        f"--dataset.repo_id={main_run.output_repo_id}",
        f"--dataset.root={main_run.output_root}",
        "--steps=3",
        "--batch_size=2",
        "--num_workers=0",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--save_freq=3",
        "--log_freq=1",
        f"--output_dir={train_dir}",
        "--env_eval_freq=0",
        # A tiny ACT; no pretrained ResNet weights (offline).
        "--policy.dim_model=32",
        "--policy.dim_feedforward=64",
        "--policy.n_heads=2",
        "--policy.n_encoder_layers=1",
        "--policy.n_vae_encoder_layers=1",
        "--policy.latent_dim=8",
        "--policy.chunk_size=10",
        "--policy.n_action_steps=10",
        "--policy.pretrained_backbone_weights=null",
    ]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=400, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-5000:]
    model_dir = train_dir / "checkpoints" / "000003" / "pretrained_model"
    weights = model_dir / "model.safetensors"
    assert weights.is_file() and weights.stat().st_size > 10_000
    from safetensors.torch import load_file

    tensors = load_file(weights)
    assert tensors and all(t.numel() > 0 for t in tensors.values())
    config = json.loads((model_dir / "config.json").read_text())
    assert config["type"] == "act"
    # The policy saw the retrieved dataset's camera, state and environment state.
    assert {CAMERA, "observation.state", "observation.environment_state"} <= set(config["input_features"])
    assert "action" in config["output_features"]
    train_config = json.loads((model_dir / "train_config.json").read_text())
    assert train_config["dataset"]["repo_id"] == main_run.output_repo_id
    assert train_config["steps"] == 3


def test_distribution_name_is_a_lerobot_policy_plugin():
    dist = importlib.metadata.distribution("lerobot_policy_sbr")
    name = dist.metadata["Name"]
    assert name.startswith("lerobot_policy_"), name
    scripts = {ep.name: ep.value for ep in dist.entry_points if ep.group == "console_scripts"}
    assert scripts.get("lerobot-sbr") == "lerobot_sbr.cli:main"


def test_register_third_party_plugins_imports_lerobot_policy_sbr(monkeypatch):
    from lerobot.utils.import_utils import register_third_party_plugins

    for module in [
        m for m in sys.modules if m == "lerobot_policy_sbr" or m.startswith("lerobot_policy_sbr.")
    ]:
        monkeypatch.delitem(sys.modules, module)
    assert "lerobot_policy_sbr" not in sys.modules
    register_third_party_plugins()
    assert "lerobot_policy_sbr" in sys.modules
