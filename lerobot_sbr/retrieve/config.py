"""The config tree of `lerobot-sbr retrieve`, parsed by draccus as LeRobot's own commands are.

Each group is a dataclass and each polymorphic part a ``draccus.ChoiceRegistry`` (``--expert.type``,
``--camera_features.type``, ``--encoder.type``, ``--method.type``); the search is the engine's own
:class:`~lerobot_sbr.engine.search.SearchConfig`. The comment above a field is its ``--help`` text. Each
group checks its own fields (``validate``); :meth:`RetrieveConfig.validate` only adds what spans groups.
"""

from __future__ import annotations

import abc
import contextlib
import dataclasses
import math
import os
from collections.abc import Iterator
from dataclasses import dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Literal

import draccus

from lerobot_sbr.datasets.camera_features import ImageFeatureOptions
from lerobot_sbr.devices import AUTO, resolve_device
from lerobot_sbr.engine.ilid import IlidConfig
from lerobot_sbr.engine.search import SearchConfig
from lerobot_sbr.engine.world_model_training import WorldModelConfig
from lerobot_sbr.errors import ParameterError, SBRError
from lerobot_sbr.retrieve.policy_context import POLICY_CONFIGS

SEED_MAX = 2**32 - 1  # numpy's seeds are 32-bit
SCRATCH_SIZE_MIN, SCRATCH_SIZE_MAX = 8, 256  # 256: 196 KB per camera frame held in memory
METHODS = ("sbr", "ilid")


@contextlib.contextmanager
def named_parameters(group: str) -> Iterator[None]:
    """Turns an engine ``ParameterError`` into an :class:`SBRError` that starts with the dotted key of the
    field, e.g. ``--search.delta``."""
    try:
        yield
    except ParameterError as e:
        raise SBRError(f"--{group}.{e.parameter}: {e}") from e


def _choice_name(config: draccus.ChoiceRegistry) -> str:
    return type(config).get_choice_name(type(config))


@dataclass
class DatasetConfig:
    """The source dataset: its imperfect episodes are searched, and it names the output by default."""

    # Source LeRobotDataset repo id, e.g. user/pour_tea (required).
    repo_id: str = ""
    # Local folder of the source dataset (otherwise the hub / HF cache).
    root: str | None = None
    # Hub revision of the source dataset.
    revision: str | None = None
    # Source episodes to leave out, e.g. '12,40-45' (those whose data or video files are missing or
    # damaged: LeRobot opens the others only).
    exclude_episodes: str | None = None
    # Features stored under other names than LeRobot's, in any dataset read (this one, an expert dataset,
    # priors): NAME=OUTPUT_NAME pairs, e.g. [observation.joint_positions=observation.state,actions=action,
    # observation.images.head_cam=observation.images.cam_high]. The output holds them under OUTPUT_NAME.
    feature_map: list[str] | None = None
    # The same for cameras, in either spelling: NAME=OUTPUT_NAME pairs, e.g. [wrist=hand].
    camera_map: list[str] | None = None
    # State/action dimension names that differ between datasets (same order): NAME=OUTPUT_NAME pairs.
    joint_map: list[str] | None = None

    def validate(self) -> None:
        if not self.repo_id:
            raise SBRError(
                "--dataset.repo_id is required (or --repo-id), e.g. --dataset.repo_id=user/pour_tea."
            )
        self.renames()
        self.joint_renames()

    def renames(self) -> dict[str, str]:
        """Every feature rename (``feature_map`` and ``camera_map``): dataset key -> output key.

        Raises:
            SBRError: A malformed pair, or a key renamed two ways.
        """
        from lerobot_sbr.datasets.source_matching import feature_renames, parse_name_map

        features = parse_name_map(
            self.feature_map,
            "--dataset.feature_map",
            "NAME=OUTPUT_NAME",
            "[observation.joint_positions=observation.state]",
        )
        cameras = parse_name_map(self.camera_map, "--dataset.camera_map")
        return feature_renames(features, cameras)

    def joint_renames(self) -> dict[str, str]:
        """``joint_map`` as a dict: a dataset's dimension name -> the output's."""
        from lerobot_sbr.datasets.source_matching import parse_name_map

        return parse_name_map(self.joint_map, "--dataset.joint_map")


@dataclass
class ExpertConfig(draccus.ChoiceRegistry, abc.ABC):
    """Which episodes are expert: exactly one rule (``--expert.type``)."""

    @property
    def type(self) -> str:
        return _choice_name(self)

    def validate(self, dataset: DatasetConfig) -> None:  # noqa: B027 (most rules have nothing to check)
        """Checks the rule against the source dataset's config."""


@ExpertConfig.register_subclass("episodes")
@dataclass
class ExpertEpisodes(ExpertConfig):
    # Expert episode indices of the source dataset, e.g. '0-19,25'.
    episodes: str = ""


@ExpertConfig.register_subclass("task")
@dataclass
class ExpertTask(ExpertConfig):
    # Episodes of the source dataset with this task string are expert.
    task: str = ""


@ExpertConfig.register_subclass("success_key")
@dataclass
class ExpertSuccessKey(ExpertConfig):
    # Per-frame boolean feature: episodes of the source whose last frame is true are expert.
    key: str = "next.success"


@ExpertConfig.register_subclass("dataset")
@dataclass
class ExpertDataset(ExpertConfig):
    # A second dataset (same features and fps) whose every episode is expert.
    repo_id: str = ""
    # Local folder of that dataset (otherwise the hub / HF cache).
    root: str | None = None

    def validate(self, dataset: DatasetConfig) -> None:
        if not self.repo_id:
            raise SBRError("--expert.type=dataset needs --expert.repo_id (the expert dataset's repo id).")
        same_root = (
            dataset.root is not None
            and self.root is not None
            and Path(dataset.root).resolve() == Path(self.root).resolve()
        )
        if same_root or (self.root is None and dataset.root is None and self.repo_id == dataset.repo_id):
            raise SBRError(
                "--expert.repo_id/--expert.root is the source dataset itself; an expert dataset must be "
                "another dataset. To take experts from the source, use --expert.type=episodes, task or "
                "success_key."
            )


@dataclass
class PriorsConfig:
    """More imperfect datasets to retrieve from (same robot, fps and features; every episode imperfect)."""

    # Prior datasets' repo ids, e.g. [lab/play,lab/other_task].
    repo_ids: list[str] = field(default_factory=list)
    # Local folders of the priors, one per repo id, same order (none: the hub / HF cache).
    roots: list[str] | None = None
    # Which prior episodes to use: [same] (those with one of the expert episodes' tasks; other tasks
    # hurt on our benchmark), [all], or task strings.
    tasks: list[str] = field(default_factory=lambda: ["same"])

    def root(self, i: int) -> str | None:
        """The folder of prior ``i`` (None: the hub / HF cache)."""
        return self.roots[i] if self.roots else None

    def validate(self, dataset: DatasetConfig, expert: ExpertConfig) -> None:
        """One root per repo id, each prior another dataset, the task rule not a mix."""
        if self.roots and len(self.roots) != len(self.repo_ids):
            raise SBRError(
                f"--priors.roots gives {len(self.roots)} folder(s) for {len(self.repo_ids)} "
                "--priors.repo_ids; give one folder per repo id, in the same order (or none to use the hub)."
            )
        seen = {_dataset_identity(dataset.repo_id, dataset.root)}
        if isinstance(expert, ExpertDataset):
            seen.add(_dataset_identity(expert.repo_id, expert.root))
        for i, repo in enumerate(self.repo_ids):
            identity = _dataset_identity(repo, self.root(i))
            if identity in seen:
                raise SBRError(
                    f"--priors.repo_ids {repo} ({self.root(i) or 'hub'}) is given twice or is the source or "
                    "expert dataset itself; each prior must be another dataset."
                )
            seen.add(identity)
        if not self.tasks or (len(self.tasks) > 1 and {"same", "all"} & set(self.tasks)):
            raise SBRError(
                f"--priors.tasks {self.tasks}: give [same], [all] or task strings, not a mix (nor nothing)."
            )


def _dataset_identity(repo_id: str, root: str | None) -> str:
    """What tells datasets apart: the resolved folder, or the repo id for one from the hub."""
    return str(Path(root).resolve()) if root else f"hub:{repo_id}"


@dataclass
class CameraFeaturesConfig(draccus.ChoiceRegistry, abc.ABC):
    """How camera frames enter the state (``--camera_features.type``)."""

    # Camera keys to use (default: every observation.images.*).
    cameras: list[str] | None = None
    # Feature cache folder (default: under the LeRobot cache).
    cache_dir: str | None = None
    # Frames per image-encoder forward (>= 1).
    batch_size: int = 64
    # Processes decoding video ahead of the image encoder (default: 0 on the CPU, up to 4 with a GPU).
    decode_workers: int | None = None

    @classmethod
    def default_choice_name(cls) -> str:
        return "auto"

    @property
    def type(self) -> str:
        return _choice_name(self)

    def options(self, device: str, progress: bool) -> ImageFeatureOptions:
        """The camera-feature options of :mod:`lerobot_sbr.datasets.camera_features`."""
        kind = None if self.type == "auto" else self.type
        return ImageFeatureOptions(
            kind=kind,
            cameras=self.cameras,
            cache_dir=self.cache_dir,
            batch_size=self.batch_size,
            decode_workers=self.decode_workers,
            device=device,
            progress=progress,
            **self._kind_options(),
        )

    def _kind_options(self) -> dict:
        return {}

    def validate(self) -> None:
        if self.batch_size < 1:
            raise SBRError(
                f"--camera_features.batch_size must be >= 1, got {self.batch_size}; the default is 64."
            )
        cpus = os.cpu_count() or 1
        if self.decode_workers is not None and not 0 <= self.decode_workers <= cpus * 4:
            raise SBRError(
                f"--camera_features.decode_workers must be in 0-{cpus * 4} (this machine has {cpus} CPUs), "
                f"got {self.decode_workers}."
            )


@CameraFeaturesConfig.register_subclass("auto")
@dataclass
class AutoCameraFeatures(CameraFeaturesConfig):
    """r3m18 when the dataset has cameras, else none."""


@CameraFeaturesConfig.register_subclass("none")
@dataclass
class NoCameraFeatures(CameraFeaturesConfig):
    """Cameras are left out of the state."""


@dataclass
class _R3MFeatures(CameraFeaturesConfig):
    # R3M weights: a local file (hub or original layout) or a hub repo id (default: the variant's repo).
    weights: str | None = None

    def _kind_options(self) -> dict:
        return {"r3m_weights": self.weights}


@CameraFeaturesConfig.register_subclass("r3m18")
@dataclass
class R3M18Features(_R3MFeatures):
    """Frozen R3M ResNet-18 features (the default when the dataset has cameras)."""

    # R3M weights: a local file (hub or original layout) or a hub repo id (default: the variant's repo).
    weights: str | None = None


@CameraFeaturesConfig.register_subclass("r3m34")
@dataclass
class R3M34Features(_R3MFeatures):
    """Frozen R3M ResNet-34 features."""

    # R3M weights: a local file (hub or original layout) or a hub repo id (default: the variant's repo).
    weights: str | None = None


@CameraFeaturesConfig.register_subclass("r3m50")
@dataclass
class R3M50Features(_R3MFeatures):
    """Frozen R3M ResNet-50 features."""

    # R3M weights: a local file (hub or original layout) or a hub repo id (default: the variant's repo).
    weights: str | None = None


@CameraFeaturesConfig.register_subclass("resnet18")
@dataclass
class ResNet18Features(CameraFeaturesConfig):
    # ImageNet ResNet-18 state dict (default: torchvision's cache).
    weights: str | None = None

    def _kind_options(self) -> dict:
        return {"resnet_weights": self.weights}


@CameraFeaturesConfig.register_subclass("scratch")
@dataclass
class ScratchFeatures(CameraFeaturesConfig):
    """A small conv encoder trained with the world model on the frames (works offline)."""

    # Side of the frames the encoder sees, 8-256 pixels.
    size: int = 32

    def _kind_options(self) -> dict:
        return {"scratch_size": self.size}

    def validate(self) -> None:
        super().validate()
        if not SCRATCH_SIZE_MIN <= self.size <= SCRATCH_SIZE_MAX:
            raise SBRError(
                f"--camera_features.size must be in {SCRATCH_SIZE_MIN}-{SCRATCH_SIZE_MAX} pixels, got "
                f"{self.size} ({3 * self.size * self.size / 1e3:.0f} KB per camera frame held in memory); "
                "the default is 32."
            )


@dataclass
class EncoderConfig(draccus.ChoiceRegistry, abc.ABC):
    """The state encoder the search runs in (``--encoder.type``)."""

    @classmethod
    def default_choice_name(cls) -> str:
        return "world_model"

    @property
    def type(self) -> str:
        return _choice_name(self)

    def world_model(self, seed: int) -> WorldModelConfig:
        """The engine's training config (defaults for ``none``, which trains nothing)."""
        return WorldModelConfig(seed=seed)

    def validate(self) -> None:  # noqa: B027
        """Checks the hyper-parameters."""


_WM = WorldModelConfig()


@dataclass
class _TrainedEncoder(EncoderConfig):
    # Width of the latent z.
    latent_dim: int = _WM.latent_dim
    # Hidden width of the MLPs.
    hidden_dim: int = _WM.hidden_dim
    # Hidden layers per MLP.
    num_layers: int = _WM.num_layers
    # Latent rollout steps H (world model).
    horizon: int = _WM.horizon
    # Per-step decay λ of the loss, in (0, 1] (world model).
    lam: float = _WM.lam
    # Gradient steps.
    steps: int = _WM.steps
    # Training windows per step.
    batch_size: int = _WM.batch_size
    # Learning rate (Adam), > 0.
    lr: float = _WM.lr
    # AdamW weight decay.
    weight_decay: float = _WM.weight_decay

    def world_model(self, seed: int) -> WorldModelConfig:
        """The engine's config: these fields, the engine's defaults for the rest (the learning-rate
        schedule and the gradient clipping)."""
        names = {f.name for f in fields(self)} & {f.name for f in fields(WorldModelConfig)}
        return WorldModelConfig(**{name: getattr(self, name) for name in sorted(names)}, seed=seed)

    def validate(self) -> None:
        if not self.lr > 0:
            raise SBRError(f"--encoder.lr must be > 0, got {self.lr}; the default is {_WM.lr}.")
        with named_parameters("encoder"):
            self.world_model(0)


@EncoderConfig.register_subclass("world_model")
@dataclass
class WorldModelEncoder(_TrainedEncoder):
    """The world model of the paper (eq. 3): an encoder trained to predict the next latents."""


@EncoderConfig.register_subclass("autoencoder")
@dataclass
class AutoencoderEncoder(_TrainedEncoder):
    """An encoder trained on reconstruction only (the paper's ablation)."""


@EncoderConfig.register_subclass("none")
@dataclass
class NoEncoder(EncoderConfig):
    """The search runs on the standardised states themselves."""


@dataclass
class MethodConfig(draccus.ChoiceRegistry, abc.ABC):
    """What selects the frames (``--method.type``): SBR's backward search or the ILID-style baseline."""

    @classmethod
    def default_choice_name(cls) -> str:
        return "sbr"

    @property
    def type(self) -> str:
        return _choice_name(self)


@MethodConfig.register_subclass("sbr")
@dataclass
class SBRMethod(MethodConfig):
    """Backward state-based search from the expert states (the paper)."""


@MethodConfig.register_subclass("ilid")
@dataclass
class IlidMethod(MethodConfig):
    """The ILID-style baseline: a state discriminator; frames whose state K steps ahead is expert-like."""

    # Discriminator probability above which a state is expert-like, in (0, 1).
    threshold: float = 0.5

    def ilid_config(self, search: SearchConfig, seed: int) -> IlidConfig:
        """The baseline's config (validated): K and γ are the search's."""
        with named_parameters("method"):
            config = IlidConfig(k=search.k, gamma=search.gamma, threshold=self.threshold, seed=seed)
            config.validate()
        return config


@dataclass
class OutputConfig:
    """The new dataset: where it goes and what it holds."""

    # Repo id of the new dataset (default: <dataset.repo_id>_sbr, or <dataset.repo_id>_sbr_unweighted with
    # for_unweighted_policy).
    repo_id: str | None = None
    # Folder of the new dataset (default: <dataset.root>_sbr, _sbr_unweighted with for_unweighted_policy, or
    # the LeRobot cache).
    root: str | None = None
    # Replace an existing output folder.
    force: bool = False
    # The policy type the output is for: sets context_before/context_after from that policy config's
    # defaults (baku_sbr: 0/9, chunk 10; act_sbr: 0/99, chunk 100; diffusion_sbr: 1/62, 2 observation
    # steps and horizon 64) and names it in the printed Next: command and the dataset card.
    policy: str = "baku_sbr"
    # Context frames (weight 0) before each segment: the policy's observation history - 1 (default: from
    # output.policy).
    context_before: int | None = None
    # Context frames (weight 0) after each segment: the policy's action chunk - 1 (default: from
    # output.policy).
    context_after: int | None = None
    # Write only retrieved frames (no weight-0 context frames, segments split at holes), for policies that
    # ignore sbr.weight (act, diffusion, ...); context_before/context_after are then unused.
    for_unweighted_policy: bool = False
    # Decode and re-encode every output frame (default: point the output's episodes at ranges of the
    # source's video files, hard-linked or copied, so no frame is decoded or re-encoded).
    reencode: bool = False
    # Print what the search retrieves; write nothing.
    dry_run: bool = False
    # With dry_run: δ values to compare, one summary row each (default: search.delta alone).
    dry_run_deltas: list[float] | None = None
    # Upload the new dataset to the hub.
    push_to_hub: bool = False
    # With push_to_hub: create a private hub repo.
    private: bool = False
    # With push_to_hub: the hub branch to push to (default: main).
    branch: str | None = None
    # Show progress bars.
    progress: bool = True

    @property
    def suffix(self) -> str:
        """What the default output repo id and folder add to the source's: ``_sbr``, or ``_sbr_unweighted``
        with ``for_unweighted_policy`` (so the two kinds of output never collide, locally or on the hub)."""
        return "_sbr_unweighted" if self.for_unweighted_policy else "_sbr"

    def default_repo_id(self, dataset: DatasetConfig) -> str:
        """The output repo id: ``repo_id``, or the source's with :attr:`suffix`."""
        return self.repo_id or f"{dataset.repo_id}{self.suffix}"

    def resolve_context(self) -> None:
        """Fills ``context_before``/``context_after`` left unset from ``policy``'s config defaults."""
        if self.context_before is None or self.context_after is None:
            from lerobot_sbr.retrieve.policy_context import policy_context

            before, after = policy_context(self.policy)
            self.context_before = before if self.context_before is None else self.context_before
            self.context_after = after if self.context_after is None else self.context_after

    def validate(self) -> None:
        if (self.context_before or 0) < 0 or (self.context_after or 0) < 0:
            raise SBRError("--output.context_before and --output.context_after must be >= 0.")
        if self.policy not in POLICY_CONFIGS:
            raise SBRError(
                f"--output.policy must be one of {', '.join(POLICY_CONFIGS)} (the policy type you will train "
                f"on the output), got {self.policy!r}; for another type set --output.context_before/"
                "--output.context_after to its observation history - 1 and action chunk - 1."
            )
        self.resolve_context()
        if self.dry_run_deltas is not None and not self.dry_run:
            raise SBRError(
                f"Several δ values ({self.dry_run_deltas}) are only allowed with --dry-run "
                "(--output.dry_run=true); pick one to write."
            )
        if self.dry_run_deltas == []:
            raise SBRError("--output.dry_run_deltas is empty; give at least one δ, e.g. [0.9,0.95].")


@dataclass
class ExperimentalConfig:
    """Departures from the paper, off by default; benchmarks/results/README.md has what each measured."""

    # Choose δ from the data (search.delta is then unused): keep the candidate δ whose experts + retrieved
    # frames best predict held-out experts' actions (a ridge fit on the states).
    auto_delta: bool = False
    # Multiply each retrieved frame's weight by how well its action agrees with a ridge fit of the expert
    # actions on the states (exp(-residual² / 2σ²), σ² the experts' own).
    action_agreement: bool = False
    # What the output's meta/stats.json holds for the observation and action features: 'output', those of
    # the output's own frames (LeRobot's usual); 'source', those of the source dataset, as BC on some of
    # its episodes (--dataset.episodes) gets.
    normalization_stats: Literal["output", "source"] = "output"


@dataclass
class RetrieveConfig:
    """Everything `lerobot-sbr retrieve` takes (``lerobot-sbr retrieve --help``)."""

    # The expert rule (required): --expert.type=episodes|task|success_key|dataset.
    expert: ExpertConfig | None = None
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    priors: PriorsConfig = field(default_factory=PriorsConfig)
    camera_features: CameraFeaturesConfig = field(default_factory=AutoCameraFeatures)
    encoder: EncoderConfig = field(default_factory=WorldModelEncoder)
    method: MethodConfig = field(default_factory=SBRMethod)
    # The backward search (the engine's SearchConfig: δ, K, γ, mode, backend); its device follows --device.
    search: SearchConfig = field(default_factory=SearchConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    experimental: ExperimentalConfig = field(default_factory=ExperimentalConfig)
    # Torch device of the image encoder, world model and search: auto (the GPU when there is one, else
    # cpu), cpu, cuda, cuda:1, mps.
    device: str = AUTO
    # Random seed, 0-4294967295: the same seed gives byte-identical outputs.
    seed: int = 0

    def validate(self) -> None:
        """Checks every group before any data is read, and resolves ``device`` (``auto`` picks one).

        Raises:
            SBRError: A value out of range or groups that do not go together; the engine configs raise
                ``ParameterError``, which names their field.
        """
        self.device = resolve_device(self.device)
        self.search = dataclasses.replace(self.search, device=self.device)
        _check_finite(self)
        if self.expert is None:
            raise SBRError(
                "Choose the expert episodes with exactly one of --expert.type=episodes, task, dataset or "
                "success_key, e.g. --expert.type=episodes --expert.episodes=0-19 (old spellings: "
                "--expert-episodes, --expert-task, --expert-repo-id, --expert-success-key)."
            )
        if not 0 <= self.seed <= SEED_MAX:
            raise SBRError(f"--seed must be in 0-{SEED_MAX} (numpy seeds are 32-bit), got {self.seed}.")
        self.dataset.validate()
        self.expert.validate(self.dataset)
        self.priors.validate(self.dataset, self.expert)
        self.camera_features.validate()
        self.encoder.validate()
        self.output.validate()
        with named_parameters("search"):
            self.search.validate()
            for delta in self.output.dry_run_deltas or []:
                SearchConfig(delta=delta)
        self._validate_method()

    def _validate_method(self) -> None:
        if isinstance(self.method, IlidMethod):
            if self.experimental.auto_delta:
                raise SBRError(
                    "--experimental.auto_delta chooses δ for --method.type=sbr; ILID has no δ (use "
                    "--method.threshold)."
                )
            self.method.ilid_config(self.search, self.seed)

    @property
    def image_options(self) -> ImageFeatureOptions:
        """The camera-feature options on the run's device."""
        return self.camera_features.options(self.device, self.output.progress)


def _check_finite(config: object, path: str = "") -> None:
    """Raises :class:`SBRError` naming the first non-finite number anywhere in the tree."""
    for f in fields(config):
        value = getattr(config, f.name)
        name = f"{path}.{f.name}" if path else f.name
        if is_dataclass(value):
            _check_finite(value, name)
        for v in value if isinstance(value, list) else [value]:
            if isinstance(v, float) and not math.isfinite(v):
                raise SBRError(f"--{name} must be a finite number, got {v}.")
