"""The ``baku_sbr`` policy in process: registration, shapes, heads, temporal ensembling, SBR weighting,
observation history, language conditioning, augmentation, the R3M option and bad input.

The end-to-end runs through ``lerobot-train`` are in ``test_baku_sbr_train.py``; the dataset writers here
are shared with it.
"""

from __future__ import annotations

import math
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import VENV_BIN
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.policies.act.modeling_act import ACTTemporalEnsembler

import lerobot_policy_sbr  # noqa: F401  (registers baku_sbr)
from lerobot_sbr.policies.baku_sbr.augmentation import color_jitter, random_shift
from lerobot_sbr.policies.baku_sbr.configuration_baku_sbr import SBR_WEIGHT_KEY, BakuSbrConfig
from lerobot_sbr.policies.baku_sbr.heads import GMMHead
from lerobot_sbr.policies.baku_sbr.modeling_baku_sbr import BakuSbrPolicy
from lerobot_sbr.policies.baku_sbr.sbr_weights import read_sbr_weights

# A tiny network: every test builds several.
TINY = dict(
    n_layers=1,
    dim_model=32,
    n_heads=2,
    dim_feedforward=64,
    token_dim=32,
    state_hidden_dim=32,
    head_hidden_dim=32,
    spatial_softmax_keypoints=8,
    device="cpu",
)
STATE, ENV, ACTION = "observation.state", "observation.environment_state", "action"
FRONT, WRIST = "observation.images.front", "observation.images.wrist"


# ------------------------------------------------------------------------------------------------------
# Dataset writers (shared with test_baku_sbr_train.py)
# ------------------------------------------------------------------------------------------------------


def camera_feature(height: int, width: int, dtype: str = "video") -> dict:
    """A LeRobot camera feature spec (HWC)."""
    return {"dtype": dtype, "shape": (height, width, 3), "names": ["height", "width", "channels"]}


def vector_feature(dim: int, dtype: str = "float32") -> dict:
    """A LeRobot vector feature spec."""
    return {"dtype": dtype, "shape": (dim,), "names": None}


def write_dataset(
    root: Path,
    repo_id: str,
    features: dict,
    episodes: list[dict[str, np.ndarray]],
    fps: int = 10,
    task: str = "do the task",
) -> Path:
    """Writes a LeRobotDataset v3 with ``LeRobotDataset.create`` (videos when a feature has dtype video).

    Args:
        episodes: ``{feature: array (T, *shape)}`` per episode; camera arrays are uint8 HWC.
    """
    from lerobot.datasets import LeRobotDataset

    use_videos = any(ft["dtype"] == "video" for ft in features.values())
    ds = LeRobotDataset.create(repo_id, fps=fps, features=features, root=root, use_videos=use_videos)
    for arrays in episodes:
        length = len(next(iter(arrays.values())))
        for t in range(length):
            frame = {}
            for key, values in arrays.items():
                ft = features[key]
                dtype = np.uint8 if ft["dtype"] in ("video", "image") else ft["dtype"]
                frame[key] = np.asarray(values[t], dtype=dtype).reshape(ft["shape"])
            frame["task"] = task
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    return Path(root)


def camera_frames(rng: np.random.Generator, length: int, height: int, width: int) -> np.ndarray:
    """A moving bright square on a noisy background, uint8 ``(T, H, W, 3)``."""
    frames = rng.integers(0, 60, (length, height, width, 3), dtype=np.uint8)
    for t in range(length):
        y, x = (3 * t) % (height - 6), (2 * t) % (width - 6)
        frames[t, y : y + 6, x : x + 6] = (255, 200, 40)
    return frames


def two_camera_episodes(
    n_episodes: int = 3, length: int = 16, sizes: tuple = ((32, 32), (32, 32)), weights: bool = True
) -> tuple[dict, list[dict]]:
    """Features and episodes of a dataset with cameras ``front`` and ``wrist``, 4-d proprio and actions
    and (optionally) an ``sbr.weight`` column with expert (1), retrieved (0.81) and context (0) frames."""
    rng = np.random.default_rng(0)
    features = {
        FRONT: camera_feature(*sizes[0]),
        WRIST: camera_feature(*sizes[1]),
        STATE: vector_feature(4),
        ACTION: vector_feature(4),
    }
    if weights:
        features[SBR_WEIGHT_KEY] = vector_feature(1)
    episodes = []
    for e in range(n_episodes):
        state = np.cumsum(rng.normal(0, 0.1, (length, 4)), axis=0).astype(np.float32)
        episode = {
            FRONT: camera_frames(rng, length, *sizes[0]),
            WRIST: camera_frames(rng, length, *sizes[1]),
            STATE: state,
            ACTION: np.tanh(state + 0.1).astype(np.float32),
        }
        if weights:
            w = np.full((length, 1), [1.0, 0.81, 0.0][e % 3], np.float32)
            w[-3:] = 0.0  # context frames after a segment
            episode[SBR_WEIGHT_KEY] = w
        episodes.append(episode)
    return features, episodes


def state_only_dataset(root: Path, weights: list[float] | None, repo_id: str = "test/state_only") -> Path:
    """Episodes of 12 frames with 3-d state and 2-d action; ``weights`` gives one weight per episode."""
    rng = np.random.default_rng(1)
    features = {STATE: vector_feature(3), ACTION: vector_feature(2)}
    if weights is not None:
        features[SBR_WEIGHT_KEY] = vector_feature(1)
    episodes = []
    for e in range(len(weights) if weights is not None else 3):
        ep = {
            STATE: rng.normal(size=(12, 3)).astype(np.float32),
            ACTION: rng.normal(size=(12, 2)).astype(np.float32),
        }
        if weights is not None:
            ep[SBR_WEIGHT_KEY] = np.full((12, 1), weights[e], np.float32)
        episodes.append(ep)
    return write_dataset(root, repo_id, features, episodes)


# ------------------------------------------------------------------------------------------------------
# Policy builders
# ------------------------------------------------------------------------------------------------------


def make_config(
    cameras: dict[str, tuple[int, int]] | None = None,
    state_dims: dict[str, int] | None = None,
    action_dim: int = 2,
    **kw,
) -> BakuSbrConfig:
    """A tiny config with the given cameras (name -> (H, W)) and state features (name -> dim)."""
    cameras = {FRONT: (24, 24)} if cameras is None else cameras
    state_dims = {STATE: 3} if state_dims is None else state_dims
    inputs = {key: PolicyFeature(FeatureType.VISUAL, (3, h, w)) for key, (h, w) in cameras.items()}
    for key, dim in state_dims.items():
        inputs[key] = PolicyFeature(FeatureType.ENV if key == ENV else FeatureType.STATE, (dim,))
    outputs = {ACTION: PolicyFeature(FeatureType.ACTION, (action_dim,))} if action_dim else {}
    return BakuSbrConfig(input_features=inputs, output_features=outputs, **{**TINY, **kw})


def observation(config: BakuSbrConfig, batch_size: int, seed: int = 0, steps: int | None = None) -> dict:
    """A random (preprocessed) observation batch for ``config``; ``steps`` adds a time axis."""
    g = torch.Generator().manual_seed(seed)
    lead = (batch_size,) if steps is None else (batch_size, steps)
    obs = {key: torch.rand(*lead, *ft.shape, generator=g) for key, ft in config.image_features.items()}
    obs |= {key: torch.randn(*lead, *ft.shape, generator=g) for key, ft in config.state_features.items()}
    return obs


def training_batch(
    config: BakuSbrConfig, batch_size: int, seed: int = 0, pad_from: int | None = None
) -> dict:
    """Observations plus an action chunk; actions from ``pad_from`` on are marked as padding."""
    g = torch.Generator().manual_seed(seed + 100)
    steps = config.n_obs_steps if config.n_obs_steps > 1 else None
    batch = observation(config, batch_size, seed, steps)
    batch[ACTION] = torch.randn(batch_size, config.chunk_size, config.action_feature.shape[0], generator=g)
    pad = torch.zeros(batch_size, config.chunk_size, dtype=torch.bool)
    if pad_from is not None:
        pad[:, pad_from:] = True
    batch[f"{ACTION}_is_pad"] = pad
    return batch


def ds_meta(root: Path, repo_id: str):
    from lerobot.datasets import LeRobotDatasetMetadata

    return LeRobotDatasetMetadata(repo_id, root=root)


# ------------------------------------------------------------------------------------------------------
# Registration
# ------------------------------------------------------------------------------------------------------


def test_lerobot_factory_resolves_baku_sbr():
    from lerobot.configs import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_policy_config, make_pre_post_processors

    assert "baku_sbr" in PreTrainedConfig.get_known_choices()
    assert get_policy_class("baku_sbr") is BakuSbrPolicy
    config = make_policy_config("baku_sbr", device="cpu")
    assert isinstance(config, BakuSbrConfig) and config.type == "baku_sbr"
    # BAKU's defaults.
    assert (config.n_layers, config.n_heads, config.dim_model, config.dropout) == (8, 4, 256, 0.1)
    assert (config.chunk_size, config.temporal_ensemble_coeff, config.action_head) == (10, 0.01, "mlp")
    assert (config.optimizer_lr, config.optimizer_weight_decay) == (1e-4, 1e-4)
    assert config.get_optimizer_preset().lr == 1e-4
    from lerobot_sbr.datasets.writing import WEIGHT_KEY

    assert config.sbr_weight_key == WEIGHT_KEY
    config = make_config()
    stats = {
        STATE: {"mean": torch.zeros(3), "std": torch.ones(3) * 2},
        ACTION: {"mean": torch.ones(2), "std": torch.ones(2)},
    }
    pre, post = make_pre_post_processors(config, dataset_stats=stats)
    out = pre({STATE: torch.full((3,), 4.0), FRONT: torch.rand(3, 24, 24), ACTION: torch.zeros(2)})
    assert torch.allclose(out[STATE], torch.full((1, 3), 2.0))  # normalised, batched
    assert torch.allclose(post(torch.zeros(1, 2)), torch.ones(1, 2))  # unnormalised


def test_plugin_discovery_registers_baku_sbr_without_importing_the_model():
    code = (
        "import sys\n"
        "from lerobot.utils.import_utils import register_third_party_plugins\n"
        "from lerobot.configs import PreTrainedConfig\n"
        "register_third_party_plugins()\n"
        "assert 'baku_sbr' in PreTrainedConfig.get_known_choices()\n"
        "print(sorted(m for m in sys.modules if m.startswith('lerobot_sbr.policies')))\n"
    )
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([str(VENV_BIN / "python"), "-c", code], capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    loaded = proc.stdout.strip().splitlines()[-1]
    assert "configuration_baku_sbr" in loaded
    assert "modeling_baku_sbr" not in loaded and "layers" not in loaded
    assert not any(name in loaded for name in ("augmentation", "encoders", "trunk", "heads"))


# ------------------------------------------------------------------------------------------------------
# Shapes and heads
# ------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("head", ["mlp", "gmm"])
def test_forward_and_action_shapes_with_two_cameras(head):
    config = make_config(
        {FRONT: (24, 24), WRIST: (24, 24)}, {STATE: 3, ENV: 4}, action_dim=5, action_head=head
    )
    policy = BakuSbrPolicy(config)
    policy.train()
    loss, info = policy.forward(training_batch(config, 4, pad_from=7))
    assert loss.ndim == 0 and torch.isfinite(loss)
    assert info["action_loss"] == pytest.approx(loss.item())
    loss.backward()
    grads = [p.grad for p in policy.parameters() if p.requires_grad]
    assert all(g is not None for g in grads) and any(g.abs().sum() > 0 for g in grads)
    per_sample, _ = policy.forward(training_batch(config, 4), reduction="none")
    assert per_sample.shape == (4,)

    policy.reset()
    obs = observation(config, 3)
    assert policy.predict_action_chunk(obs).shape == (3, 10, 5)
    assert policy.select_action(obs).shape == (3, 5)
    assert not policy.training


def test_gmm_nll_is_the_mixture_log_likelihood_of_the_valid_actions():
    torch.manual_seed(0)
    chunk, action_dim, modes = 3, 2, 4
    head = GMMHead(8, 16, 1, chunk, action_dim, modes, min_std=1e-3, inference="mode")
    features = torch.randn(5, 8)
    actions = torch.randn(5, chunk, action_dim)
    logits, means, stds = head(features)
    assert logits.shape == (5, modes) and means.shape == stds.shape == (5, modes, chunk * action_dim)
    assert (stds >= 1e-3).all()
    D = torch.distributions  # noqa: N806

    def reference(valid_steps: int) -> torch.Tensor:
        n = valid_steps * action_dim
        mixture = D.MixtureSameFamily(
            D.Categorical(logits=logits), D.Independent(D.Normal(means[..., :n], stds[..., :n]), 1)
        )
        return -mixture.log_prob(actions.reshape(5, -1)[:, :n]) / (chunk * action_dim)

    valid = torch.ones(5, chunk, dtype=torch.bool)
    assert torch.allclose(
        head.per_sample_loss((logits, means, stds), actions, valid), reference(chunk), atol=1e-5
    )
    valid[:, 2:] = False  # the last step is padding: the marginal over the first two steps
    assert torch.allclose(
        head.per_sample_loss((logits, means, stds), actions, valid), reference(2), atol=1e-5
    )
    # The mode is the mean of the most likely component.
    best = logits.argmax(-1)
    assert torch.allclose(
        head.act((logits, means, stds)), means[torch.arange(5), best].view(5, chunk, action_dim)
    )


@pytest.mark.parametrize("head", ["mlp", "gmm"])
def test_padded_actions_do_not_change_the_loss(head):
    config = make_config(action_head=head, chunk_size=4)
    policy = BakuSbrPolicy(config).eval()  # eval: no dropout or augmentation, so forward is deterministic
    batch = training_batch(config, 3, pad_from=2)
    loss = policy.forward(batch)[0]
    batch[ACTION][:, 2:] += 100.0
    assert torch.allclose(policy.forward(batch)[0], loss)
    batch[ACTION][:, 1] += 1.0
    assert not torch.allclose(policy.forward(batch)[0], loss)


# ------------------------------------------------------------------------------------------------------
# Temporal ensembling and chunk execution
# ------------------------------------------------------------------------------------------------------


def test_temporal_ensembling_equals_a_hand_computation():
    coeff, chunk = 0.3, 4
    config = make_config(chunk_size=chunk, temporal_ensemble_coeff=coeff)
    policy = BakuSbrPolicy(config).eval()
    observations = [observation(config, 2, seed=t) for t in range(7)]
    chunks = [policy.predict_action_chunk(obs) for obs in observations]  # (2, chunk, 2) each
    assert not torch.allclose(chunks[0], chunks[1])
    policy.reset()
    actions = [policy.select_action(obs) for obs in observations]
    for t, action in enumerate(actions):
        # Chunks predicted at steps s = t - chunk + 1 .. t hold an action for step t; the oldest gets exp(0).
        sources = range(max(0, t - chunk + 1), t + 1)
        weights = [math.exp(-coeff * i) for i in range(len(sources))]
        expected = sum(w * chunks[s][:, t - s] for w, s in zip(weights, sources, strict=True)) / sum(weights)
        assert torch.allclose(action, expected, atol=1e-6), t
    # The policy uses LeRobot's ACT ensembler (an online implementation); a fresh one agrees.
    assert isinstance(policy.temporal_ensembler, ACTTemporalEnsembler)
    act = ACTTemporalEnsembler(coeff, chunk)
    for t, c in enumerate(chunks):
        assert torch.allclose(act.update(c.clone()), actions[t], atol=1e-6)
    # reset() starts a new episode: the first action is the first chunk's first action again.
    policy.reset()
    assert torch.allclose(policy.select_action(observations[3]), chunks[3][:, 0])


def test_plain_chunk_execution_runs_n_action_steps_per_prediction():
    config = make_config(chunk_size=5, temporal_ensemble_coeff=None, n_action_steps=3)
    policy = BakuSbrPolicy(config).eval()
    calls = []
    original = policy.predict_action_chunk

    def counting(batch):
        calls.append(1)
        return original(batch)

    policy.predict_action_chunk = counting
    obs = [observation(config, 2, seed=t) for t in range(6)]
    chunk0, chunk3 = original(obs[0]), original(obs[3])
    actions = [policy.select_action(o) for o in obs]
    assert len(calls) == 2
    for i in range(3):
        assert torch.allclose(actions[i], chunk0[:, i]) and torch.allclose(actions[3 + i], chunk3[:, i])


def test_ensembler_forgets_on_reset():
    ens = ACTTemporalEnsembler(0.01, 3)
    a = ens.update(torch.ones(1, 3, 2))
    assert torch.equal(a, torch.ones(1, 2))
    ens.reset()
    assert torch.equal(ens.update(torch.zeros(1, 3, 2)), torch.zeros(1, 2))


# ------------------------------------------------------------------------------------------------------
# SBR weights
# ------------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def weighted_dataset(tmp_path_factory) -> Path:
    """State-only dataset of 4 episodes x 12 frames with weights 1, 0.5, 0, 0.25."""
    return state_only_dataset(tmp_path_factory.mktemp("weighted") / "ds", [1.0, 0.5, 0.0, 0.25])


def test_weights_are_read_by_global_index_and_scale_the_loss(weighted_dataset):
    meta = ds_meta(weighted_dataset, "test/state_only")
    config = make_config(cameras={}, state_dims={STATE: 3}, chunk_size=3)
    policy = BakuSbrPolicy(config, dataset_meta=meta).eval()
    expected = np.repeat([1.0, 0.5, 0.0, 0.25], 12).astype(np.float32)
    assert torch.equal(policy.sbr_weights, torch.from_numpy(expected))
    assert "sbr_weights" not in policy.state_dict()  # not saved with the checkpoint

    batch = training_batch(config, 6, pad_from=2)
    batch["index"] = torch.tensor([0, 13, 25, 40, 47, 30])  # weights 1, .5, 0, .25, .25, 0
    w = torch.tensor([1.0, 0.5, 0.0, 0.25, 0.25, 0.0])
    config.use_sbr_weights = False
    plain, info = policy.forward(batch, reduction="none")
    assert "sbr_weight_mean" not in info
    assert torch.allclose(policy.forward(batch)[0], plain.mean())
    config.use_sbr_weights = True
    loss, info = policy.forward(batch)
    assert torch.allclose(loss, (plain * w).sum() / w.sum())
    assert info["sbr_weight_mean"] == pytest.approx(w.mean().item())
    assert not torch.allclose(loss, plain.mean())
    # reduction="none" (for --sample_weighting): per-sample losses whose mean is the weighted loss.
    per_sample, _ = policy.forward(batch, reduction="none")
    assert torch.allclose(per_sample, plain * w * 6 / w.sum()) and torch.allclose(per_sample.mean(), loss)
    # A batch-level weight column wins over the lookup.
    batch[SBR_WEIGHT_KEY] = torch.ones(6, 1)
    assert torch.allclose(policy.forward(batch)[0], plain.mean())
    del batch[SBR_WEIGHT_KEY]

    # A batch of weight-0 (context) frames contributes no gradient.
    policy.train()
    batch["index"] = torch.tensor([24, 25, 26, 27, 28, 29])
    loss, _ = policy.forward(batch)
    loss.backward()
    assert loss.item() == 0.0
    assert all(p.grad is None or p.grad.abs().sum() == 0 for p in policy.parameters())


def test_weight_lookup_errors(weighted_dataset):
    config = make_config(cameras={}, chunk_size=3)
    policy = BakuSbrPolicy(config, dataset_meta=ds_meta(weighted_dataset, "test/state_only"))
    batch = training_batch(config, 2)
    with pytest.raises(KeyError, match="no 'index'"):
        policy.forward(batch)
    batch["index"] = torch.tensor([3, 48])
    with pytest.raises(IndexError, match="another dataset"):
        policy.forward(batch)


def test_dataset_without_weight_column_trains_unweighted(tmp_path):
    root = state_only_dataset(tmp_path / "plain", None, repo_id="test/plain")
    config = make_config(cameras={}, chunk_size=3)
    policy = BakuSbrPolicy(config, dataset_meta=ds_meta(root, "test/plain")).eval()
    assert policy.sbr_weights.numel() == 0
    batch = training_batch(config, 4) | {"index": torch.arange(4)}
    assert torch.allclose(policy.forward(batch)[0], policy.forward(batch, reduction="none")[0].mean())
    # Asking for the weights of a dataset that has none is an error, not silent unweighted training.
    config.sbr_weights_root = str(root)
    with pytest.raises(ValueError, match="no 'sbr.weight'"):
        BakuSbrPolicy(config)


def test_weights_of_a_retrieval_output_match_its_column(main_run):
    from lerobot.datasets import LeRobotDataset

    weights = read_sbr_weights(main_run.output_root, SBR_WEIGHT_KEY)
    ds = LeRobotDataset(main_run.output_repo_id, root=main_run.output_root)
    column = np.asarray(ds.hf_dataset[SBR_WEIGHT_KEY], dtype=np.float32).reshape(-1)
    index = np.asarray(ds.hf_dataset["index"])
    assert len(weights) == ds.num_frames and np.array_equal(weights[index], column)
    assert {0.0, 1.0} <= set(np.unique(column).tolist())


def test_negative_weights_are_rejected(tmp_path):
    root = state_only_dataset(tmp_path / "neg", [1.0, -0.5], repo_id="test/neg")
    with pytest.raises(ValueError, match="negative or non-finite"):
        read_sbr_weights(root, SBR_WEIGHT_KEY)


# ------------------------------------------------------------------------------------------------------
# History, language, augmentation, resizing
# ------------------------------------------------------------------------------------------------------


def test_observation_history():
    config = make_config({FRONT: (24, 24)}, n_obs_steps=3, chunk_size=4)
    assert config.observation_delta_indices == [-2, -1, 0] and config.action_delta_indices == [0, 1, 2, 3]
    policy = BakuSbrPolicy(config)
    policy.train()
    loss, _ = policy.forward(training_batch(config, 2))
    assert torch.isfinite(loss)
    policy.reset()
    obs = [observation(config, 2, seed=t) for t in range(4)]
    first = policy.select_action(obs[0])
    # At the first step the history is the first observation repeated, as predict_action_chunk assumes.
    policy.reset()
    assert torch.allclose(policy.predict_action_chunk(obs[0])[:, 0], first)
    for o in obs:
        policy.select_action(o)
    assert all(len(q) == 3 for q in policy._queues.values())
    with pytest.raises(ValueError, match="n_obs_steps"):
        policy.predict_action_chunk(observation(config, 2, steps=2))


def test_language_conditioning_uses_the_task():
    config = make_config(use_language=True, task_embedding_dim=16)
    policy = BakuSbrPolicy(config).eval()
    obs = observation(config, 2)
    a = policy.predict_action_chunk(obs | {"task": ["pick the red cup", "pick the red cup"]})
    b = policy.predict_action_chunk(obs | {"task": ["open the drawer", "pick the red cup"]})
    assert torch.allclose(a[1], b[1]) and not torch.allclose(a[0], b[0])
    policy.train()
    loss, _ = policy.forward(training_batch(config, 2) | {"task": ["open the drawer", "pour tea"]})
    loss.backward()
    assert policy.model.image_encoder.film[0].weight.grad.abs().sum() > 0
    assert policy.model.prompt_proj.weight.grad.abs().sum() > 0
    with pytest.raises(KeyError, match="task"):
        policy.forward(training_batch(config, 2))


def test_random_shift_and_color_jitter():
    torch.manual_seed(0)
    images = torch.rand(6, 3, 10, 12)
    shifted = random_shift(images, 2)
    assert shifted.shape == images.shape
    padded = torch.nn.functional.pad(images, (2, 2, 2, 2), mode="replicate")
    for i in range(6):  # every output is a crop of the padded image
        crops = [padded[i, :, y : y + 10, x : x + 12] for y in range(5) for x in range(5)]
        assert any(torch.equal(shifted[i], c) for c in crops)
    jittered = color_jitter(images, 0.3)
    assert jittered.shape == images.shape and jittered.min() >= 0 and jittered.max() <= 1
    assert not torch.allclose(jittered, images)
    assert torch.equal(color_jitter(images, 0.0), images) and torch.equal(random_shift(images, 0), images)
    # Augmentation runs in training only.
    config = make_config(dropout=0.0)
    policy = BakuSbrPolicy(config)
    obs = observation(config, 2)
    policy.eval()
    evals = [policy.model(policy._inputs(obs)) for _ in range(2)]
    policy.train()
    train = policy.model(policy._inputs(obs))
    assert torch.equal(evals[0], evals[1]) and not torch.allclose(train, evals[0])


def test_cameras_of_different_sizes_need_resize_images():
    cameras = {FRONT: (32, 32), WRIST: (24, 40)}
    with pytest.raises(ValueError, match=r"different sizes.*resize_images=\[H,W\]"):
        BakuSbrPolicy(make_config(cameras))
    config = make_config(cameras, resize_images=[20, 20])
    policy = BakuSbrPolicy(config)
    assert policy.predict_action_chunk(observation(config, 2)).shape == (2, 10, 2)


def test_bad_configurations_are_explained():
    with pytest.raises(ValueError, match="predicts the 'action' feature, but the dataset has none"):
        BakuSbrPolicy(make_config(action_dim=0))
    with pytest.raises(ValueError, match="at least one camera"):
        BakuSbrPolicy(make_config(cameras={}, state_dims={}))
    with pytest.raises(ValueError, match="n_action_steps"):
        make_config(n_action_steps=5)
    with pytest.raises(ValueError, match="action_head"):
        make_config(action_head="diffusion")
    with pytest.raises(ValueError, match="film=false"):
        make_config(vision_backbone="r3m18", use_language=True)


def test_checkpoint_of_another_policy_type_is_rejected(tmp_path):
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy

    base = make_config()
    act = ACTConfig(
        input_features=base.input_features,
        output_features=base.output_features,
        device="cpu",
        dim_model=16,
        n_heads=2,
        dim_feedforward=16,
        n_encoder_layers=1,
        n_vae_encoder_layers=1,
        latent_dim=4,
        chunk_size=4,
        n_action_steps=4,
        pretrained_backbone_weights=None,
    )
    ACTPolicy(act).save_pretrained(tmp_path / "act")
    with pytest.raises(ValueError, match="got one of type 'act': the checkpoint belongs to another"):
        BakuSbrPolicy.from_pretrained(tmp_path / "act")


def test_save_and_reload_gives_the_same_actions(tmp_path):
    config = make_config({FRONT: (24, 24), WRIST: (24, 24)}, action_head="gmm")
    policy = BakuSbrPolicy(config).eval()
    obs = observation(config, 2)
    before = policy.predict_action_chunk(obs)
    policy.save_pretrained(tmp_path / "ckpt")
    loaded = BakuSbrPolicy.from_pretrained(tmp_path / "ckpt")
    assert isinstance(loaded.config, BakuSbrConfig) and loaded.config.action_head == "gmm"
    assert torch.equal(loaded.predict_action_chunk(obs), before)


# ------------------------------------------------------------------------------------------------------
# R3M
# ------------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def r3m_weights(tmp_path_factory) -> Path:
    """A (randomly initialised) ResNet-18 in R3M's hub layout (``convnet.*`` keys)."""
    import torchvision

    torch.manual_seed(0)
    state = {f"convnet.{k}": v for k, v in torchvision.models.resnet18(weights=None).state_dict().items()}
    path = tmp_path_factory.mktemp("r3m") / "pytorch_model.bin"
    torch.save(state, path)
    return path


@pytest.mark.parametrize("freeze", [True, False])
def test_r3m_backbone_frozen_or_fine_tuned(r3m_weights, tmp_path, freeze):
    config = make_config(
        {FRONT: (24, 24)},
        vision_backbone="r3m18",
        r3m_weights=str(r3m_weights),
        freeze_vision_backbone=freeze,
    )
    policy = BakuSbrPolicy(config)
    r3m = policy.model.image_encoder.r3m
    reference = torch.load(r3m_weights)["convnet.conv1.weight"]
    assert torch.equal(r3m.convnet.conv1.weight, reference)  # the R3M weights were loaded
    policy.train()
    assert r3m.training is not freeze
    loss, _ = policy.forward(training_batch(config, 2))
    loss.backward()
    conv_grad = r3m.convnet.conv1.weight.grad
    if freeze:
        assert conv_grad is None and not any(p.requires_grad for p in r3m.parameters())
    else:
        assert conv_grad is not None and conv_grad.abs().sum() > 0
    assert policy.model.image_encoder.proj.weight.grad is not None
    # The checkpoint holds the R3M weights: reloading does not need the weights file.
    policy.eval()
    obs = observation(config, 1)
    before = policy.predict_action_chunk(obs)
    policy.save_pretrained(tmp_path / "ckpt")
    moved = r3m_weights.with_suffix(".moved")
    r3m_weights.rename(moved)
    try:
        loaded = BakuSbrPolicy.from_pretrained(tmp_path / "ckpt")
    finally:
        moved.rename(r3m_weights)
    assert torch.allclose(loaded.predict_action_chunk(obs), before, atol=1e-6)


def test_r3m_backbone_needs_weights(tmp_path):
    config = make_config(vision_backbone="r3m18", r3m_weights=str(tmp_path / "missing.bin"))
    with pytest.raises(ValueError, match="does not exist"):
        BakuSbrPolicy(config)


def test_resize_images_uses_the_retrieval_paths_antialiased_resize():
    from lerobot_sbr.frozen_encoders import resize_frames

    big = make_config({FRONT: (32, 32)}, resize_images=[16, 16])
    small = make_config({FRONT: (16, 16)})
    policy = BakuSbrPolicy(big).eval()
    reference = BakuSbrPolicy(small).eval()
    reference.load_state_dict(policy.state_dict())
    obs = observation(big, 2)
    resized = resize_frames(obs[FRONT], (16, 16))
    assert torch.equal(
        resized,
        torch.nn.functional.interpolate(
            obs[FRONT], size=(16, 16), mode="bilinear", antialias=True, align_corners=False
        ),
    )
    chunk = policy.predict_action_chunk(obs)
    assert torch.allclose(chunk, reference.predict_action_chunk(obs | {FRONT: resized}), atol=1e-6)
    aliased = torch.nn.functional.interpolate(obs[FRONT], size=(16, 16), mode="bilinear", align_corners=False)
    assert not torch.allclose(chunk, reference.predict_action_chunk(obs | {FRONT: aliased}), atol=1e-6)
