"""The config tree of `lerobot-sbr make-dataset`, parsed by draccus as `lerobot-sbr retrieve`'s is.

The generator is a ``draccus.ChoiceRegistry`` (``--generator.type=toy-reach|metaworld|pointmaze``), each
kind with its own fields, so a field of one kind cannot be given for another; ``--output.*`` names the
folder written and ``--seed`` seeds everything. The comment above a field is its ``--help`` text.

The old spellings (``make-dataset metaworld --task pick-place-v3 --n-expert 10 --out DIR``) are the
:data:`ALIASES` below, rewritten by :func:`lerobot_sbr.command_config.spellings.translate_argv` with the
kind as the first argument. Nothing here imports a generator: building the tree needs neither MetaWorld
nor MuJoCo.
"""

from __future__ import annotations

import abc
import json
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import draccus

from lerobot_sbr.command_config.spellings import Alias, Spellings
from lerobot_sbr.errors import SBRError

if TYPE_CHECKING:
    from lerobot_sbr.sim.metaworld_data import MetaWorldDataConfig
    from lerobot_sbr.sim.pointmaze_data import PointMazeDataConfig
    from lerobot_sbr.sim.toy_reach import ToyReachConfig

PROG = "lerobot-sbr make-dataset"
SEED_MAX = 2**32 - 1  # numpy's seeds are 32-bit

# The flags of `make-dataset` before its config tree: each the dotted key it sets.
ALIASES: dict[str, Alias] = {
    "out": Alias("output.root"),
    "repo_id": Alias("output.repo_id"),
    "force": Alias("output.force", "switch"),
    "n_expert": Alias("generator.n_expert"),
    "n_imperfect": Alias("generator.n_imperfect"),
    "image_size": Alias("generator.image_size"),
    "episode_length": Alias("generator.episode_length"),
    "task": Alias("generator.task"),
    "cameras": Alias("generator.cameras", "list"),
    "mix": Alias("generator.mix", "list"),
    "maze": Alias("generator.maze"),
}
SPELLINGS = Spellings(aliases=ALIASES)


@dataclass
class GeneratorConfig(draccus.ChoiceRegistry, abc.ABC):
    """What to generate (``--generator.type``)."""

    @property
    def type(self) -> str:
        return type(self).get_choice_name(type(self))


@GeneratorConfig.register_subclass("toy-reach")
@dataclass
class ToyReachGenerator(GeneratorConfig):
    """A 2-D point arm that picks a block and places it on a goal (no simulator needed)."""

    # Expert episodes (written first).
    n_expert: int = 10
    # Imperfect episodes (noisy, random, recovery, wrong goal, failed grasp, cycled).
    n_imperfect: int = 40
    # Side of the top-down camera observation.images.top, 0 for none.
    image_size: int = 0

    def generator_config(self, seed: int) -> ToyReachConfig:
        """The generator's own settings."""
        from lerobot_sbr.sim.toy_reach import ToyReachConfig

        return ToyReachConfig(
            n_expert=self.n_expert, n_imperfect=self.n_imperfect, image_size=self.image_size, seed=seed
        )


@GeneratorConfig.register_subclass("metaworld")
@dataclass
class MetaWorldGenerator(GeneratorConfig):
    """A MetaWorld v3 task: its scripted expert and imperfect episodes (the [sim] extra)."""

    # MetaWorld v3 task.
    task: str = "pick-place-v3"
    # Expert episodes (written first, episodes 0..n_expert-1).
    n_expert: int = 20
    # Imperfect episodes, cycling through mix.
    n_imperfect: int = 100
    # Most frames per episode at 80 fps.
    episode_length: int = 200
    # Side of the rendered cameras, 0 for none, else at least 32.
    image_size: int = 64
    # MetaWorld cameras to record (each may be comma-separated); default [corner2,gripperPOV].
    cameras: list[str] | None = None
    # Imperfect kinds, cycled in order (repeat one to weight it); default all of noisy_0.3 noisy_0.6
    # noisy_1.0 wrong_goal failed_grasp random recovery (noisy_<σ> takes any σ > 0); detour only when
    # named; cloned: D4RL-style BC rollouts and extra demonstrations.
    mix: list[str] | None = None

    def generator_config(self, seed: int) -> MetaWorldDataConfig:
        """The generator's own settings (``mix`` presets expanded, cameras split at commas)."""
        from lerobot_sbr.sim.metaworld_data import MetaWorldDataConfig, parse_mix

        defaults = MetaWorldDataConfig()
        cameras = defaults.cameras
        if self.cameras is not None:
            cameras = tuple(c.strip() for v in self.cameras for c in str(v).split(",") if c.strip())
        return MetaWorldDataConfig(
            task=self.task,
            n_expert=self.n_expert,
            n_imperfect=self.n_imperfect,
            episode_length=self.episode_length,
            image_size=self.image_size,
            cameras=cameras,
            seed=seed,
            mix=defaults.mix if self.mix is None else parse_mix(self.mix),
        )


@GeneratorConfig.register_subclass("pointmaze")
@dataclass
class PointMazeGenerator(GeneratorConfig):
    """D4RL maze2d-style navigation on gymnasium-robotics' PointMaze (the [sim] extra)."""

    # D4RL maze layout: umaze, medium or large.
    maze: str = "umaze"
    # Expert episodes: the waypoint planner to the maze's goal.
    n_expert: int = 5
    # Random-goal planner episodes.
    n_imperfect: int = 100
    # Frames of each random-goal episode; 0: the maze's horizon (300, 600 or 800).
    episode_length: int = 0

    def generator_config(self, seed: int) -> PointMazeDataConfig:
        """The generator's own settings."""
        from lerobot_sbr.sim.pointmaze_data import PointMazeDataConfig

        return PointMazeDataConfig(
            maze=self.maze,
            n_expert=self.n_expert,
            n_imperfect=self.n_imperfect,
            imperfect_length=self.episode_length,
            seed=seed,
        )


@dataclass
class MakeDatasetOutput:
    """Where the dataset goes."""

    # Folder to write the dataset to (required).
    root: str = ""
    # Repo id of the dataset; default lerobot_sbr/toy_reach, lerobot_sbr/metaworld_<task> or
    # lerobot_sbr/pointmaze_<maze>.
    repo_id: str | None = None
    # Replace an existing folder.
    force: bool = False


@dataclass
class MakeDatasetConfig:
    """Everything `lerobot-sbr make-dataset` takes (``lerobot-sbr make-dataset --help``)."""

    # The generator (required): --generator.type=toy-reach|metaworld|pointmaze, or the kind as the first
    # argument (make-dataset metaworld --task ...).
    generator: GeneratorConfig | None = None
    output: MakeDatasetOutput = field(default_factory=MakeDatasetOutput)
    # Seed of everything (initial states, noise, goals), 0-4294967295: the same seed gives the same files.
    seed: int = 0

    def validate(self) -> None:
        """Checks what the generator configs do not (the generators check their own fields).

        Raises:
            SBRError: No generator, no output folder or a seed out of range.
        """
        if self.generator is None:
            kinds = "|".join(GeneratorConfig.get_known_choices())
            raise SBRError(
                f"Choose what to generate: --generator.type={kinds}, or the kind as the first argument, "
                "e.g. `lerobot-sbr make-dataset toy-reach --out DIR`."
            )
        if not self.output.root:
            raise SBRError("--output.root (or --out) is required: the folder to write the dataset to.")
        if not 0 <= self.seed <= SEED_MAX:
            raise SBRError(f"--seed must be in 0-{SEED_MAX} (numpy seeds are 32-bit), got {self.seed}.")


def generator_fields(kind: str) -> list[str]:
    """The field names of the generator ``kind`` (``--generator.<name>``)."""
    cls = GeneratorConfig.get_choice_class(kind)
    return list(cls.__dataclass_fields__)


def dotted_args(values: dict[str, Any], prefix: str = "") -> list[str]:
    """A nested mapping of the tree as dotted ``--key=value`` arguments, e.g. ``{"generator": {"mix":
    ["cloned"]}}`` as ``["--generator.mix=[\\"cloned\\"]"]`` (values as JSON, which draccus reads as YAML;
    strings as they are)."""
    args = []
    for name, value in values.items():
        key = f"{prefix}.{name}" if prefix else name
        if isinstance(value, dict):
            args += dotted_args(value, key)
        elif value is not None:
            args.append(f"--{key}={value if isinstance(value, str) else json.dumps(value)}")
    return args


def data_settings(values: Any, kind: str, set_elsewhere: dict[str, str], where: str) -> dict[str, Any]:
    """``values``, a part of the make-dataset tree (a benchmark config's ``data``, e.g. ``{"generator":
    {"mix": ["cloned"], "image_size": 0}}``), type-checked for the generator ``kind``.

    Args:
        values: The nested mapping; ``generator.type`` may be left out (it is ``kind``).
        kind: The generator kind the caller runs.
        set_elsewhere: Dotted keys the caller sets itself (``generator.task``, ``seed``, ...) -> the
            caller's own key that sets it, refused here.
        where: What the message starts with (the caller's file and key).

    Raises:
        SBRError: Not a mapping, an unknown key, another kind's field, a wrong type or a key the caller sets.
    """
    from lerobot_sbr.command_config.config_file import check_mapping

    if not isinstance(values, dict) or not isinstance(values.get("generator", {}), dict):
        raise SBRError(
            f"{where} must be a mapping like {{'generator': {{'image_size': 0}}}}, got {values!r}."
        )
    tree = {**values, "generator": {"type": kind, **values.get("generator", {})}}
    if tree["generator"]["type"] != kind:
        raise SBRError(f"{where}: generator.type is {kind} here, got {tree['generator']['type']!r}.")
    checked = check_mapping(MakeDatasetConfig, tree, where, PROG)
    for key, own in set_elsewhere.items():
        node: Any = checked
        for part in key.split("."):
            node = node.get(part) if isinstance(node, dict) else None
        if node is not None:
            raise SBRError(f"{where}: {key} is set by {own!r}; give it there.")
    checked["generator"].pop("type")
    return checked
