"""``baku_sbr`` through the real ``lerobot-train`` CLI (subprocesses, CPU, tiny networks).

Train on a dataset with two video cameras and proprio, checkpoint, resume, fine-tune with
``--policy.path``, reload with ``BakuSbrPolicy.from_pretrained``; the GMM head with
``--sample_weighting``; SBR weights decide what is learned; bad datasets fail with clear messages.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from test_baku_sbr import (
    ACTION,
    FRONT,
    STATE,
    WRIST,
    camera_feature,
    two_camera_episodes,
    vector_feature,
    write_dataset,
)
from train_cli import good_action, lerobot_train, load_with_processors, model_dir, output

from lerobot_sbr.policies.baku_sbr.configuration_baku_sbr import SBR_WEIGHT_KEY
from lerobot_sbr.policies.baku_sbr.modeling_baku_sbr import BakuSbrPolicy

pytestmark = pytest.mark.slow

TINY_POLICY = [
    "--policy.type=baku_sbr",
    "--policy.device=cpu",
    "--policy.push_to_hub=false",
    "--policy.n_layers=1",
    "--policy.dim_model=32",
    "--policy.n_heads=2",
    "--policy.dim_feedforward=64",
    "--policy.token_dim=32",
    "--policy.state_hidden_dim=32",
    "--policy.head_hidden_dim=32",
    "--policy.spatial_softmax_keypoints=8",
]


# ------------------------------------------------------------------------------------------------------
# Two video cameras + proprio: train, checkpoint, resume, fine-tune, reload
# ------------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def two_camera_dataset(tmp_path_factory) -> Path:
    """3 episodes x 16 frames, video cameras front and wrist (32x32), proprio, actions, SBR weights."""
    features, episodes = two_camera_episodes()
    return write_dataset(tmp_path_factory.mktemp("two_cam") / "ds", "test/two_cam", features, episodes)


@pytest.fixture(scope="module")
def trained(two_camera_dataset, tmp_path_factory) -> Path:
    """A 4-step run (checkpoints at steps 2 and 4) on the two-camera dataset."""
    work = tmp_path_factory.mktemp("train_two_cam")
    run_dir = work / "run"
    proc = lerobot_train(
        [
            *TINY_POLICY,
            "--dataset.repo_id=test/two_cam",
            f"--dataset.root={two_camera_dataset}",
            "--steps=4",
            "--save_freq=2",
            "--batch_size=4",
            f"--output_dir={run_dir}",
        ],
        cwd=work,
    )
    assert proc.returncode == 0, output(proc)
    (run_dir / "train.log").write_text(proc.stdout + proc.stderr)
    return run_dir


def test_train_on_two_video_cameras_writes_checkpoints(trained):
    log = (trained / "train.log").read_text()
    assert "SBR weights from" in log and "48 frames, 26 with weight > 0" in log
    for step in (2, 4):
        path = model_dir(trained, step)
        assert (path / "model.safetensors").stat().st_size > 50_000
        config = json.loads((path / "config.json").read_text())
        assert config["type"] == "baku_sbr"
        assert {FRONT, WRIST, STATE} == set(config["input_features"])
        assert config["output_features"][ACTION]["shape"] == [4]
        assert (path / "policy_preprocessor.json").is_file()
    steps = [line for line in log.splitlines() if "step:" in line and "loss:" in line]
    assert len(steps) == 4 and "sbr_weight_mean" in steps[0]


def test_reload_and_act_on_dataset_frames(trained, two_camera_dataset):
    from lerobot.datasets import LeRobotDataset

    policy, pre, post = load_with_processors(model_dir(trained, 4))
    assert policy.sbr_weights.numel() == 0  # no dataset at inference: nothing to weight
    ds = LeRobotDataset("test/two_cam", root=two_camera_dataset)
    frames = [ds[i] for i in (0, 20)]
    batch = {key: torch.stack([f[key] for f in frames]) for key in (FRONT, WRIST, STATE)}
    assert batch[FRONT].shape == (2, 3, 32, 32)
    batch = pre(batch)
    chunk = policy.predict_action_chunk(batch)
    assert chunk.shape == (2, 10, 4) and torch.isfinite(chunk).all()
    policy.reset()
    action = post(policy.select_action(batch))
    assert action.shape == (2, 4) and torch.isfinite(action).all()
    # With temporal ensembling the first action of an episode is the first chunk's first action.
    assert torch.allclose(action, post(chunk[:, 0]), atol=1e-5)


def test_resume_continues_from_the_last_checkpoint(trained):
    config_path = trained / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
    proc = lerobot_train(["--resume=true", f"--config_path={config_path}", "--steps=6"], cwd=trained.parent)
    assert proc.returncode == 0, output(proc)
    log = proc.stdout + proc.stderr
    assert "Resuming data order" in log
    steps = [line.split("step:")[1].split()[0] for line in log.splitlines() if " step:" in line]
    assert steps == ["5", "6"]
    state = json.loads(
        (trained / "checkpoints" / "000006" / "training_state" / "training_step.json").read_text()
    )
    assert state["step"] == 6


def test_fine_tune_starts_from_the_checkpoint(trained, two_camera_dataset, tmp_path):
    from safetensors.torch import load_file

    source = model_dir(trained, 4)
    # lr = 0: if the weights came from the checkpoint, fine-tuning leaves them exactly as they were.
    proc = lerobot_train(
        [
            f"--policy.path={source}",
            "--policy.optimizer_lr=0",
            "--dataset.repo_id=test/two_cam",
            f"--dataset.root={two_camera_dataset}",
            "--steps=2",
            "--batch_size=4",
            f"--output_dir={tmp_path / 'finetune'}",
        ],
        cwd=tmp_path,
    )
    assert proc.returncode == 0, output(proc)
    before = load_file(source / "model.safetensors")
    after = load_file(model_dir(tmp_path / "finetune", 2) / "model.safetensors")
    assert before.keys() == after.keys()
    assert all(torch.equal(before[k], after[k]) for k in before)
    config = json.loads((model_dir(tmp_path / "finetune", 2) / "config.json").read_text())
    assert config["type"] == "baku_sbr" and config["pretrained_path"] == str(source)


# ------------------------------------------------------------------------------------------------------
# GMM head, --sample_weighting, a real retrieval output
# ------------------------------------------------------------------------------------------------------


def test_gmm_head_history_and_language_with_sample_weighting_on_a_retrieval_output(main_run, tmp_path):
    run_dir = tmp_path / "gmm"
    proc = lerobot_train(
        [
            *TINY_POLICY,
            "--policy.action_head=gmm",
            "--policy.n_obs_steps=2",  # observation history through LeRobot's delta timestamps
            "--policy.use_language=true",  # the task strings reach the policy through the preprocessor
            "--policy.task_embedding_dim=16",
            f"--dataset.repo_id={main_run.output_repo_id}",
            f"--dataset.root={main_run.output_root}",
            "--sample_weighting.type=uniform",  # forward(batch, reduction="none")
            "--steps=3",
            "--batch_size=4",
            f"--output_dir={run_dir}",
        ],
        cwd=tmp_path,
    )
    assert proc.returncode == 0, output(proc)
    log = proc.stdout + proc.stderr
    assert "SBR weights from" in log and "sample_weight" in log
    losses = [float(line.split(" loss:")[1].split()[0]) for line in log.splitlines() if " loss:" in line]
    assert len(losses) == 3 and all(np.isfinite(losses))
    policy = BakuSbrPolicy.from_pretrained(model_dir(run_dir, 3))
    assert policy.config.action_head == "gmm" and policy.config.n_obs_steps == 2
    assert policy.config.use_language
    camera = "observation.images.top"
    obs = {
        camera: torch.rand(2, *policy.config.image_features[camera].shape),
        "observation.state": torch.randn(2, 3),
        "observation.environment_state": torch.randn(2, 4),
        "task": "pick the block and place it on the goal",
    }
    assert policy.predict_action_chunk(obs).shape == (2, 10, 3)
    assert policy.select_action(obs).shape == (2, 3)


# ------------------------------------------------------------------------------------------------------
# SBR weights decide what is learned
# ------------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def adversarial_dataset(tmp_path_factory) -> Path:
    """8 episodes x 25 frames of random 2-d states: even episodes (weight 1) act ``good_action``, odd ones
    (weight 0, e.g. context frames) act ``-good_action`` on states from the same distribution."""
    rng = np.random.default_rng(0)
    features = {STATE: vector_feature(2), ACTION: vector_feature(2), SBR_WEIGHT_KEY: vector_feature(1)}
    episodes = []
    for e in range(8):
        state = rng.uniform(-1, 1, (25, 2)).astype(np.float32)
        sign, weight = (1.0, 1.0) if e % 2 == 0 else (-1.0, 0.0)
        episodes.append(
            {
                STATE: state,
                ACTION: sign * good_action(state),
                SBR_WEIGHT_KEY: np.full((25, 1), weight, np.float32),
            }
        )
    return write_dataset(
        tmp_path_factory.mktemp("adversarial") / "ds", "test/adversarial", features, episodes
    )


def train_and_predict(dataset: Path, tmp_path: Path, extra: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Trains 80 steps on ``dataset``; returns held-out states and the trained policy's actions."""
    run_dir = tmp_path / "run"
    proc = lerobot_train(
        [
            *TINY_POLICY,
            "--dataset.repo_id=test/adversarial",
            f"--dataset.root={dataset}",
            "--policy.chunk_size=1",
            "--policy.dropout=0",
            "--policy.optimizer_lr=3e-3",
            "--steps=80",
            "--batch_size=64",
            "--log_freq=20",
            f"--output_dir={run_dir}",
            *extra,
        ],
        cwd=tmp_path,
    )
    assert proc.returncode == 0, output(proc)
    policy, pre, post = load_with_processors(model_dir(run_dir, 80))
    states = np.random.default_rng(1).uniform(-0.9, 0.9, (64, 2)).astype(np.float32)
    policy.reset()
    actions = post(policy.select_action(pre({STATE: torch.from_numpy(states)})))
    return states, actions.numpy()


def test_weighted_training_follows_the_weighted_frames(adversarial_dataset, tmp_path):
    states, actions = train_and_predict(adversarial_dataset, tmp_path, [])
    error = np.abs(actions - good_action(states)).mean()
    # Ignoring the weights, the best fit is the mixture's mean (~0): an error of ~|good_action| ~ 0.6.
    assert error < 0.25, error


def test_without_weights_the_adversarial_frames_pull_the_policy_away(adversarial_dataset, tmp_path):
    # The control of the test above: the same run with the weights switched off does not learn the
    # weighted behaviour, so the test above fails when weights are ignored.
    states, actions = train_and_predict(adversarial_dataset, tmp_path, ["--policy.use_sbr_weights=false"])
    error = np.abs(actions - good_action(states)).mean()
    assert error > 0.45, error


# ------------------------------------------------------------------------------------------------------
# Bad input
# ------------------------------------------------------------------------------------------------------


def test_dataset_without_action_fails_clearly(tmp_path):
    rng = np.random.default_rng(0)
    root = write_dataset(
        tmp_path / "no_action",
        "test/no_action",
        {STATE: vector_feature(3), "observation.environment_state": vector_feature(2)},
        [{STATE: rng.normal(size=(8, 3)), "observation.environment_state": rng.normal(size=(8, 2))}],
    )
    proc = lerobot_train(
        [*TINY_POLICY, "--dataset.repo_id=test/no_action", f"--dataset.root={root}", "--steps=1"],
        cwd=tmp_path,
    )
    assert proc.returncode != 0
    assert "baku_sbr predicts the 'action' feature, but the dataset has none" in proc.stderr, output(proc)


def test_cameras_of_different_sizes_fail_clearly(tmp_path):
    features, episodes = two_camera_episodes(1, 6, sizes=((32, 32), (24, 40)), weights=False)
    for key in (FRONT, WRIST):  # images (not videos): the check happens before any decoding
        features[key] = camera_feature(*features[key]["shape"][:2], dtype="image")
    root = write_dataset(tmp_path / "mixed", "test/mixed", features, episodes)
    proc = lerobot_train(
        [*TINY_POLICY, "--dataset.repo_id=test/mixed", f"--dataset.root={root}", "--steps=1"], cwd=tmp_path
    )
    assert proc.returncode != 0
    assert "The cameras have different sizes" in proc.stderr, output(proc)
    assert "--policy.resize_images=[H,W]" in proc.stderr
