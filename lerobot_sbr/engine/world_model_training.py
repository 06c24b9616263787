"""Training the world model on windows of consecutive frames, and embedding states with it."""

from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, dataclass, field
from typing import Literal

import numpy as np
import torch
from tqdm.auto import tqdm

from lerobot_sbr.engine.world_model import WorldModel
from lerobot_sbr.errors import ParameterError, SBRError

EncoderMode = Literal["world_model", "autoencoder", "none"]
ENCODER_MODES: tuple[str, ...] = ("world_model", "autoencoder", "none")

logger = logging.getLogger(__name__)


@dataclass
class WorldModelConfig:
    """Hyper-parameters of the world model and its training.

    Attributes:
        latent_dim: Width of the latent z.
        hidden_dim: Width of the MLPs' hidden layers.
        num_layers: Hidden layers per MLP.
        horizon: H, the number of latent rollout steps per window (windows hold H+1 frames).
        lam: λ, the per-step decay of the loss.
        steps: Gradient steps.
        batch_size: Windows per step.
        lr: Peak AdamW learning rate, reached after the warm-up and decayed along a cosine after it.
        weight_decay: AdamW weight decay.
        seed: Seed of initialisation and window sampling.
        warmup_fraction: Share of ``steps`` over which the learning rate rises linearly from 0 to ``lr``.
        min_lr_fraction: The learning rate at the last step, as a fraction of ``lr`` (end of the cosine).
        grad_clip_norm: Largest global gradient norm per step (larger gradients are scaled down; 10 as in
            LeRobot's optimizer configs); 0 turns clipping off.
    """

    latent_dim: int = 32
    hidden_dim: int = 128
    num_layers: int = 2
    horizon: int = 5
    lam: float = 0.9
    steps: int = 1500
    batch_size: int = 128
    lr: float = 1e-3
    weight_decay: float = 1e-5
    seed: int = 0
    warmup_fraction: float = 0.05
    min_lr_fraction: float = 0.05
    grad_clip_norm: float = 10.0

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raises :class:`ParameterError` naming the first field out of range; construction runs it too."""
        if not 0 < self.lam <= 1:
            raise ParameterError("lam", f"World-model lam (λ) must be in (0, 1], got {self.lam}.")
        for name in ("latent_dim", "hidden_dim", "num_layers", "steps", "batch_size"):
            if getattr(self, name) < 1:
                raise ParameterError(name, f"World-model {name} must be >= 1, got {getattr(self, name)}.")
        if self.horizon < 0:
            raise ParameterError("horizon", f"World-model horizon must be >= 0, got {self.horizon}.")
        for name in ("warmup_fraction", "min_lr_fraction"):
            if not 0 <= getattr(self, name) <= 1:
                raise ParameterError(
                    name, f"World-model {name} must be in [0, 1], got {getattr(self, name)}."
                )
        if not self.grad_clip_norm >= 0:
            raise ParameterError(
                "grad_clip_norm",
                f"World-model grad_clip_norm must be >= 0 (0: off), got {self.grad_clip_norm}.",
            )

    def learning_rate(self, step: int) -> float:
        """The learning rate at gradient step ``step`` (0-based): linear warm-up, then cosine decay.

        Args:
            step: The step, 0 to ``steps - 1``.
        """
        warmup = round(self.warmup_fraction * self.steps)
        if step < warmup:
            return self.lr * (step + 1) / warmup
        decay_steps = max(1, self.steps - warmup - 1)
        progress = min(1.0, (step - warmup) / decay_steps)
        floor = self.min_lr_fraction
        return self.lr * (floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * progress)))


# Points of the report's loss curve: each is the mean loss over one block of len(losses) // 20 steps.
LOSS_CURVE_POINTS = 20
# The final loss counts as "far above its best" beyond this multiple of the best block mean.
UNSTABLE_LOSS_RATIO = 2.0


@dataclass
class TrainingLog:
    """What training did: the loss of every step (and its two terms), the gradient norms, and timings."""

    losses: list[float] = field(default_factory=list)
    reconstruction: list[float] = field(default_factory=list)
    latent: list[float] = field(default_factory=list)
    grad_norms: list[float] = field(default_factory=list)
    grad_clip_norm: float = 0.0
    horizon: int = 0
    seconds: float = 0.0
    cached: bool = False  # read back from the world-model cache, not trained in this run

    def block_means(self) -> tuple[int, list[float]]:
        """The steps per block and the mean loss of each whole block of them, in order (about
        ``LOSS_CURVE_POINTS`` blocks; a tail shorter than a block is left out)."""
        block = max(1, len(self.losses) // LOSS_CURVE_POINTS)
        whole = len(self.losses) - len(self.losses) % block
        means = np.asarray(self.losses[:whole], dtype=np.float64).reshape(-1, block).mean(axis=1)
        return block, [float(m) for m in means]

    def instability_warning(self) -> str | None:
        """A sentence when the last block's mean loss is far above the best block's, else None."""
        block, means = self.block_means()
        if len(means) < 2:
            return None
        best, last = min(means), means[-1]
        if not last > UNSTABLE_LOSS_RATIO * best:
            return None
        step = (int(np.argmin(means)) + 1) * block
        return (
            f"World-model training ended at loss {last:.4g} (mean of the last {block} steps), "
            f"{last / max(best, 1e-12):.1f}x its best {best:.4g} (steps up to {step}): training was "
            "unstable and the latents may be poor; try a lower learning rate (lr) or more steps (steps)."
        )

    def to_dict(self) -> dict:
        """Returns a compact JSON-serialisable summary: first/best/last losses and the loss curve as the
        mean of each block of ``loss_curve_block_steps`` steps (not the whole curve)."""
        block, means = self.block_means()
        norms = np.asarray(self.grad_norms, dtype=np.float64)
        clip = self.grad_clip_norm
        return {
            "horizon": self.horizon,
            "seconds": round(self.seconds, 3),
            "cached": self.cached,
            "loss_first": self.losses[0] if self.losses else None,
            "loss_last_mean": means[-1] if means else None,
            "loss_best_mean": min(means) if means else None,
            "loss_curve_block_steps": block,
            "loss_curve_block_means": means,
            "grad_norm_max": float(norms.max()) if len(norms) else None,
            "grad_clip_norm": clip,
            "clipped_steps": int((norms > clip).sum()) if clip > 0 else 0,
            "warning": self.instability_warning(),
        }


def window_starts(episode_index: np.ndarray, horizon: int) -> np.ndarray:
    """Indices t such that frames t..t+horizon exist and share one episode.

    Args:
        episode_index: Episode of every frame, shape (N,), frames of one episode contiguous and in order.
        horizon: H; a window holds H+1 frames.
    """
    episode_index = np.asarray(episode_index)
    n = len(episode_index)
    if n <= horizon:
        return np.zeros(0, dtype=np.int64)
    starts = np.arange(n - horizon)
    return starts[episode_index[starts] == episode_index[starts + horizon]]


def _effective_horizon(episode_index: np.ndarray, horizon: int) -> int:
    _, lengths = np.unique(episode_index, return_counts=True)
    longest = int(lengths.max())
    if longest <= horizon:
        logger.warning(
            "Longest episode has %d frames; world-model horizon cut from %d to %d.",
            longest,
            horizon,
            longest - 1,
        )
        return longest - 1
    return horizon


def train_world_model(
    states: np.ndarray,
    actions: np.ndarray,
    episode_index: np.ndarray,
    config: WorldModelConfig,
    mode: EncoderMode = "world_model",
    device: str = "cpu",
    progress: bool = True,
    images: np.ndarray | torch.Tensor | None = None,
) -> tuple[WorldModel, TrainingLog]:
    """Trains the world model (or a plain autoencoder) on all episodes.

    Args:
        states: Standardised states, shape (N, S).
        actions: Standardised actions, shape (N, A).
        episode_index: Episode of each frame, shape (N,), frames of an episode contiguous and in order.
        config: Model and training hyper-parameters.
        mode: ``world_model`` (eq. 3) or ``autoencoder`` (reconstruction term only).
        device: Torch device.
        progress: Show a tqdm bar.
        images: Optional uint8 camera frames (N, cameras, 3, size, size), encoded by a conv net trained
            jointly (the ``scratch`` image features) and reconstructed by the decoder.

    Returns:
        The trained model (in eval mode) and a log of its losses.
    """
    if mode not in ("world_model", "autoencoder"):
        raise ParameterError(
            "mode", f"Cannot train an encoder for mode {mode!r}; use world_model or autoencoder."
        )
    config.validate()  # the config is mutable: it may have changed since it was built
    states_t = torch.as_tensor(np.asarray(states, dtype=np.float32), device=device)
    actions_t = torch.as_tensor(np.asarray(actions, dtype=np.float32), device=device)
    if len(states_t) != len(actions_t) or len(states_t) != len(episode_index):
        raise SBRError("states, actions and episode_index must have one row per frame.")
    horizon = _effective_horizon(episode_index, config.horizon) if mode == "world_model" else 0
    windows = _Windows(
        states=states_t,
        actions=actions_t,
        images=_image_tensor(images, len(states_t), device),
        horizon=horizon,
        starts=torch.as_tensor(window_starts(episode_index, horizon), device=device),
        offsets=torch.arange(horizon + 1, device=device),
    )
    generator = torch.Generator(device="cpu").manual_seed(config.seed)
    torch.manual_seed(config.seed)
    model = _new_model(windows, config, device)
    log = _fit(model, windows, config, mode, generator, progress)
    model.eval()
    return model, log


@dataclass
class _Windows:
    """The training frames on the device, and the first frame of every window of ``horizon + 1`` frames."""

    states: torch.Tensor
    actions: torch.Tensor
    images: torch.Tensor | None
    horizon: int
    starts: torch.Tensor
    offsets: torch.Tensor

    def sample(self, batch_size: int, generator: torch.Generator) -> torch.Tensor:
        """Frame indices (batch_size, horizon + 1) of ``batch_size`` windows drawn with ``generator``."""
        pick = torch.randint(len(self.starts), (batch_size,), generator=generator).to(self.starts.device)
        return self.starts[pick, None] + self.offsets[None, :]


def _image_tensor(
    images: np.ndarray | torch.Tensor | None, num_frames: int, device: str
) -> torch.Tensor | None:
    """The camera frames on the device (None without cameras), checked to be uint8, one row per frame."""
    if images is None:
        return None
    images_t = torch.as_tensor(np.asarray(images), device=device)
    if images_t.dtype != torch.uint8 or images_t.ndim != 5 or len(images_t) != num_frames:
        raise SBRError("images must be uint8 (frames, cameras, 3, size, size) with one row per frame.")
    return images_t


def _new_model(windows: _Windows, config: WorldModelConfig, device: str) -> WorldModel:
    """A freshly initialised model for the windows' widths (from the current torch seed)."""
    images = windows.images
    model = WorldModel(
        windows.states.shape[1],
        windows.actions.shape[1],
        config.latent_dim,
        config.hidden_dim,
        config.num_layers,
        image_shape=None if images is None else tuple(images.shape[1:]),
    ).to(device)
    if images is not None:
        model.set_image_stats(images)
    return model


def _fit(
    model: WorldModel,
    windows: _Windows,
    config: WorldModelConfig,
    mode: EncoderMode,
    generator: torch.Generator,
    progress: bool,
) -> TrainingLog:
    """Runs the AdamW steps on windows drawn with ``generator``, with the learning-rate schedule of
    :meth:`WorldModelConfig.learning_rate` and gradient-norm clipping; leaves the model in train mode and
    logs a warning when the loss ends far above its best."""
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    log = TrainingLog(horizon=windows.horizon, grad_clip_norm=config.grad_clip_norm)
    t0 = time.perf_counter()
    bar = tqdm(range(config.steps), desc=f"Training {mode.replace('_', ' ')}", disable=not progress)
    model.train()
    image_buffer = None  # the normalised frames of a step, written into the same memory every step
    for step in bar:
        idx = windows.sample(config.batch_size, generator)
        window_images = None
        if windows.images is not None:
            window_images = model.normalize_images(windows.images[idx], out=image_buffer)
            image_buffer = window_images
        loss, parts = model.loss(
            windows.states[idx],
            windows.actions[idx],
            config.lam,
            use_dynamics=mode == "world_model",
            images=window_images,
        )
        for group in optimizer.param_groups:
            group["lr"] = config.learning_rate(step)
        log.grad_norms.append(clipped_step(model, optimizer, loss, config.grad_clip_norm))
        log.losses.append(float(loss.detach()))
        log.reconstruction.append(parts["reconstruction"])
        log.latent.append(parts["latent"])
        if len(log.losses) % 50 == 0:
            bar.set_postfix(loss=f"{np.mean(log.losses[-50:]):.4f}")
    log.seconds = time.perf_counter() - t0
    warning = log.instability_warning()
    if warning:
        logger.warning(warning)
    return log


def clipped_step(
    model: torch.nn.Module, optimizer: torch.optim.Optimizer, loss: torch.Tensor, clip: float
) -> float:
    """One optimiser step on ``loss`` with the global gradient norm clipped to ``clip`` (0: not clipped).

    Returns:
        The gradient norm before clipping.
    """
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    params = [p for p in model.parameters() if p.grad is not None]
    max_norm = clip if clip > 0 else math.inf
    norm = torch.nn.utils.clip_grad_norm_(params, max_norm)
    optimizer.step()
    return float(norm)


@torch.no_grad()
def encode_states(
    model: WorldModel,
    states: np.ndarray,
    device: str = "cpu",
    batch_size: int = 4096,
    progress: bool = True,
    images: np.ndarray | torch.Tensor | None = None,
) -> np.ndarray:
    """Returns ``q(s)`` for every row of ``states`` (and its uint8 frames) as a float32 array, in batches."""
    out = []
    bar = tqdm(range(0, len(states), batch_size), desc="Embedding states", disable=not progress)
    for i in bar:
        chunk = torch.as_tensor(np.asarray(states[i : i + batch_size], dtype=np.float32), device=device)
        frames = None
        if images is not None:
            frames = torch.as_tensor(np.asarray(images[i : i + batch_size]), device=device)
            frames = model.normalize_images(frames)
        out.append(model.encode(chunk, frames).float().cpu().numpy())
    return np.concatenate(out) if out else np.zeros((0, model.encoder[-1].out_features), np.float32)


def embed(
    states: np.ndarray,
    actions: np.ndarray,
    episode_index: np.ndarray,
    mode: EncoderMode = "world_model",
    config: WorldModelConfig | None = None,
    device: str = "cpu",
    progress: bool = True,
    images: np.ndarray | None = None,
) -> tuple[np.ndarray, WorldModel | None, TrainingLog | None]:
    """Maps standardised states to the space the search runs in, for one of the three encoder modes.

    ``images`` (uint8 frames for the ``scratch`` image features) need a trained encoder, so not mode ``none``.

    Returns:
        The embeddings (N, latent_dim) — the states themselves for mode ``none`` — the model and its log.
    """
    if mode not in ENCODER_MODES:
        raise ParameterError(
            "mode", f"Unknown encoder mode {mode!r}; choose one of {', '.join(ENCODER_MODES)}."
        )
    if mode == "none":
        if images is not None:
            raise ParameterError(
                "mode",
                "Encoder mode 'none' searches on the raw states, which cannot hold camera frames; use mode "
                "world_model or autoencoder to train an encoder on them, or pass no images.",
            )
        return np.asarray(states, dtype=np.float32), None, None
    model, log = train_world_model(
        states, actions, episode_index, config or WorldModelConfig(), mode, device, progress, images
    )
    return encode_states(model, states, device, progress=progress, images=images), model, log


def config_dict(config: WorldModelConfig) -> dict:
    """Returns the config as a plain dict (for reports)."""
    return asdict(config)
