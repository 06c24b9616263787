"""Configuration of the ``baku_sbr`` policy: a BAKU-like transformer trained with per-frame SBR weights.

Importing this module registers the policy type ``baku_sbr`` with LeRobot (``--policy.type=baku_sbr``). It
imports nothing heavy (no torchvision); the network lives in ``modeling_baku_sbr`` and is imported by
LeRobot's factory only when a policy is built.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import FeatureType, NormalizationMode, PolicyFeature, PreTrainedConfig
from lerobot.optim import AdamWConfig
from lerobot.utils.constants import ACTION

# The output column the policy weights its loss by (re-exported; defined once in lerobot_sbr.constants).
from lerobot_sbr.constants import WEIGHT_KEY as SBR_WEIGHT_KEY

VISION_BACKBONES = ("baku_resnet18", "r3m18", "r3m34", "r3m50")
ACTION_HEADS = ("mlp", "gmm")
MLP_LOSSES = ("mse", "l1")
GMM_INFERENCE = ("mode", "sample")


@PreTrainedConfig.register_subclass("baku_sbr")
@dataclass
class BakuSbrConfig(PreTrainedConfig):
    """Configuration of :class:`~lerobot_sbr.policies.baku_sbr.modeling_baku_sbr.BakuSbrPolicy`.

    The defaults follow BAKU (Haldar et al. 2024): a shared ResNet-18 image encoder trained from scratch (cut
    after its second stage, GroupNorm, spatial softmax to one 512-d token per camera), one MLP token per
    state feature, a causal GPT trunk (8 layers, 4 heads, width 256, dropout 0.1) over the observation
    tokens of each step followed by a learnable action token, a deterministic MLP action head predicting
    chunks of 10 actions, and temporal ensembling at inference.

    Inputs: every ``observation.images.*`` camera (all of one size, or resized to ``resize_images``), and
    every state feature (``observation.state``, ``observation.environment_state``, ...), each as one token.
    At least one camera or state feature is required, and ``action`` is the only output.

    SBR weights: when the training dataset has a ``sbr.weight`` column (what ``lerobot-sbr retrieve``
    writes), the loss of each frame is scaled by its weight and normalised by the batch's weight sum. The
    column is read once from the dataset's parquet files when the policy is built and looked up by the
    batch's global frame ``index`` (the preprocessor drops unknown batch keys but keeps ``index``). A
    dataset without the column trains unweighted.

    Args:
        n_obs_steps: Observation history length (current step and ``n_obs_steps - 1`` before it).
        chunk_size: Actions predicted per step.
        n_action_steps: Actions executed from each chunk when temporal ensembling is off; must be 1 with it.
        temporal_ensemble_coeff: ``m`` of the ensembling weights ``exp(-m i)`` (``i = 0`` the oldest
            prediction of the current step); ``None`` executes chunks as predicted.
        vision_backbone: ``baku_resnet18`` (BAKU's encoder, trained from scratch) or an R3M variant
            (``r3m18``, ``r3m34``, ``r3m50``, loaded with :func:`lerobot_sbr.frozen_encoders.load_r3m`).
        r3m_weights: Local file or hub repo id of the R3M weights (None: the variant's default repo).
        freeze_vision_backbone: Keep R3M frozen (eval mode, no gradients); False fine-tunes it.
        resnet_stages: Residual stages of the BAKU ResNet-18 kept (1 to 4; BAKU cuts after the second).
        groupnorm_channels_per_group: Channels per GroupNorm group in the BAKU encoder.
        spatial_softmax_keypoints: Keypoints of the spatial-softmax head.
        resize_images: ``[height, width]`` every camera is resized to before the encoder (bilinear with
            antialiasing, as the retrieval encoders: :func:`lerobot_sbr.frozen_encoders.resize_frames`); None
            requires all cameras to have the same size.
        token_dim: Width of the observation tokens (encoder outputs) before the trunk's input projection.
        state_hidden_dim: Hidden width of the per-state-feature MLPs.
        dim_model: Trunk width.
        n_layers: Trunk layers.
        n_heads: Attention heads.
        dim_feedforward: Hidden width of the trunk's feed-forward blocks.
        dropout: Dropout in the trunk (attention, residual and embedding).
        action_head: ``mlp`` (deterministic) or ``gmm`` (Gaussian mixture trained by negative log-likelihood).
        head_hidden_dim: Hidden width of the action head.
        head_layers: Hidden layers of the action head.
        mlp_loss: Loss of the MLP head, ``mse`` or ``l1``.
        gmm_modes: Mixture components of the GMM head.
        gmm_min_std: Lower bound on the GMM standard deviations (in normalised action units).
        gmm_inference: ``mode`` (mean of the most likely component) or ``sample`` at inference.
        use_language: Condition on the ``task`` string: FiLM on the image encoder and a prompt token.
        task_embedder: Sentence embedding of the task: ``hash`` (a built-in hashed character n-gram
            embedding, no download) or a sentence-transformers model name (needs that package).
        task_embedding_dim: Width of the ``hash`` embedding (a sentence-transformers model sets its own).
        film: Apply FiLM from the task embedding to the image encoder (with ``use_language``).
        augment_shift_pad: Random-shift augmentation (replicate-pad by this many pixels, random crop back)
            on camera frames during training; 0 disables it.
        augment_color_jitter: Strength of the random brightness, contrast and saturation jitter during
            training (factors drawn from ``[1 - s, 1 + s]``); 0 disables it.
        use_sbr_weights: Scale each frame's loss by its SBR weight when the dataset has the column.
        sbr_weight_key: Name of the weight column.
        sbr_weights_root: Root of the dataset to read the weights from; None uses the training dataset.
        optimizer_lr: AdamW learning rate.
        optimizer_weight_decay: AdamW weight decay.
        optimizer_grad_clip_norm: Gradient clipping norm.
    """

    # Input / output structure.
    n_obs_steps: int = 1
    chunk_size: int = 10
    n_action_steps: int = 1
    temporal_ensemble_coeff: float | None = 0.01

    # Images are normalised inside the policy (ImageNet statistics, or R3M's own), after augmentation.
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.MEAN_STD,
            "ENV": NormalizationMode.MEAN_STD,
            "ACTION": NormalizationMode.MEAN_STD,
        }
    )

    # Image encoder.
    vision_backbone: str = "baku_resnet18"
    r3m_weights: str | None = None
    freeze_vision_backbone: bool = True
    resnet_stages: int = 2
    groupnorm_channels_per_group: int = 16
    spatial_softmax_keypoints: int = 64
    resize_images: list[int] | None = None
    token_dim: int = 512
    state_hidden_dim: int = 256

    # Trunk.
    dim_model: int = 256
    n_layers: int = 8
    n_heads: int = 4
    dim_feedforward: int = 1024
    dropout: float = 0.1

    # Action head.
    action_head: str = "mlp"
    head_hidden_dim: int = 256
    head_layers: int = 2
    mlp_loss: str = "mse"
    gmm_modes: int = 5
    gmm_min_std: float = 1e-4
    gmm_inference: str = "mode"

    # Language conditioning.
    use_language: bool = False
    task_embedder: str = "hash"
    task_embedding_dim: int = 384
    film: bool = True

    # Training augmentation.
    augment_shift_pad: int = 4
    augment_color_jitter: float = 0.2

    # SBR weights.
    use_sbr_weights: bool = True
    sbr_weight_key: str = SBR_WEIGHT_KEY
    sbr_weights_root: str | None = None

    # Training preset.
    optimizer_lr: float = 1e-4
    optimizer_weight_decay: float = 1e-4
    optimizer_grad_clip_norm: float = 10.0

    def __post_init__(self):
        super().__post_init__()
        if self.n_obs_steps < 1:
            raise ValueError(f"`n_obs_steps` must be at least 1, got {self.n_obs_steps}.")
        if self.chunk_size < 1:
            raise ValueError(f"`chunk_size` must be at least 1, got {self.chunk_size}.")
        if self.temporal_ensemble_coeff is not None and self.n_action_steps != 1:
            raise ValueError(
                "`n_action_steps` must be 1 with temporal ensembling (the policy is queried every step); "
                f"got {self.n_action_steps}. Set --policy.n_action_steps=1 or "
                "--policy.temporal_ensemble_coeff=null."
            )
        if not 1 <= self.n_action_steps <= self.chunk_size:
            raise ValueError(
                f"`n_action_steps` ({self.n_action_steps}) must be between 1 and `chunk_size` "
                f"({self.chunk_size})."
            )
        _check_choice("vision_backbone", self.vision_backbone, VISION_BACKBONES)
        _check_choice("action_head", self.action_head, ACTION_HEADS)
        _check_choice("mlp_loss", self.mlp_loss, MLP_LOSSES)
        _check_choice("gmm_inference", self.gmm_inference, GMM_INFERENCE)
        if not 1 <= self.resnet_stages <= 4:
            raise ValueError(f"`resnet_stages` must be between 1 and 4, got {self.resnet_stages}.")
        if self.dim_model % self.n_heads != 0:
            raise ValueError(
                f"`dim_model` ({self.dim_model}) must be a multiple of `n_heads` ({self.n_heads})."
            )
        if self.resize_images is not None and (len(self.resize_images) != 2 or min(self.resize_images) < 8):
            raise ValueError(
                f"`resize_images` must be [height, width], each at least 8; got {self.resize_images}."
            )
        if self.gmm_modes < 1 or self.gmm_min_std <= 0:
            raise ValueError("`gmm_modes` must be at least 1 and `gmm_min_std` positive.")
        if self.augment_shift_pad < 0 or not 0 <= self.augment_color_jitter < 1:
            raise ValueError("`augment_shift_pad` must be >= 0 and `augment_color_jitter` in [0, 1).")
        if self.uses_r3m and self.use_language and self.film:
            raise ValueError(
                "FiLM conditions the BAKU ResNet, not R3M. With an R3M backbone set --policy.film=false "
                "(the task still enters as a prompt token)."
            )
        if self.uses_r3m and self.normalization_mapping.get("VISUAL") != NormalizationMode.IDENTITY:
            raise ValueError(
                "R3M normalises camera frames itself: keep normalization_mapping VISUAL = IDENTITY."
            )

    @property
    def uses_r3m(self) -> bool:
        """Whether the image encoder is an R3M ResNet."""
        return self.vision_backbone.startswith("r3m")

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(
            lr=self.optimizer_lr,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> None:
        return None

    @property
    def state_features(self) -> dict[str, PolicyFeature]:
        """Non-image inputs (``observation.state``, ``observation.environment_state``, ...): a token each."""
        if not self.input_features:
            return {}
        return {
            key: ft
            for key, ft in self.input_features.items()
            if ft.type in (FeatureType.STATE, FeatureType.ENV)
        }

    def validate_features(self) -> None:
        """Checks the input and output features; raises ``ValueError`` naming the problem and the fix."""
        action = (self.output_features or {}).get(ACTION)
        if action is None:
            raise ValueError(
                "baku_sbr predicts the 'action' feature, but the dataset has none (its features: "
                f"{sorted(self.input_features or {})}). Train on a dataset with an 'action' column."
            )
        if len(action.shape) != 1:
            raise ValueError(f"'action' must be a vector, got shape {tuple(action.shape)}.")
        if not self.image_features and not self.state_features:
            raise ValueError(
                "baku_sbr needs at least one camera (observation.images.*) or state feature "
                "(observation.state, observation.environment_state) among its inputs."
            )
        for key, ft in self.state_features.items():
            if len(ft.shape) != 1:
                raise ValueError(f"State feature {key} must be a vector, got shape {tuple(ft.shape)}.")
        shapes = {key: tuple(ft.shape) for key, ft in self.image_features.items()}
        for key, shape in shapes.items():
            if len(shape) != 3 or shape[0] != 3:
                raise ValueError(f"Camera {key} must be RGB (3, H, W), got shape {shape}.")
        if self.resize_images is None and len(set(shapes.values())) > 1:
            listing = ", ".join(f"{key} {shape[1]}x{shape[2]}" for key, shape in shapes.items())
            raise ValueError(
                f"The cameras have different sizes ({listing}); the shared image encoder takes one size. "
                "Resize them in the policy with --policy.resize_images=[H,W] (e.g. [96,96])."
            )

    @property
    def observation_delta_indices(self) -> list[int] | None:
        if self.n_obs_steps == 1:
            return None
        return list(range(1 - self.n_obs_steps, 1))

    @property
    def action_delta_indices(self) -> list[int]:
        return list(range(self.chunk_size))

    @property
    def reward_delta_indices(self) -> None:
        return None


def _check_choice(name: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ValueError(f"`{name}` must be one of {list(choices)}, got {value!r}.")
