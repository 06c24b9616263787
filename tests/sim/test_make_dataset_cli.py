"""`lerobot-sbr make-dataset`'s config tree: the old spellings, the generator kinds' own fields, config files
and bad input. Parsing only (no simulator); the generators' tests write the datasets."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from lerobot_sbr.errors import SBRError
from lerobot_sbr.sim.command import config_from_args
from lerobot_sbr.sim.make_dataset_config import (
    GeneratorConfig,
    MetaWorldGenerator,
    PointMazeGenerator,
    ToyReachGenerator,
    dotted_args,
)
from lerobot_sbr.sim.metaworld_data import MetaWorldDataConfig
from lerobot_sbr.sim.pointmaze_data import PointMazeDataConfig
from lerobot_sbr.sim.toy_reach import ToyReachConfig

REPO = Path(__file__).resolve().parents[2]

SAME_CONFIGS = [
    (
        "metaworld --task push-v3 --n-expert 10 --n-imperfect 4 --mix cloned --image-size 0 --out /d/mw "
        "--seed 3 --force --repo-id u/mw --episode-length 40",
        "--generator.type=metaworld --generator.task=push-v3 --generator.n_expert=10 "
        "--generator.n_imperfect=4 --generator.mix=[cloned] --generator.image_size=0 --output.root=/d/mw "
        "--seed=3 --output.force=true --output.repo_id=u/mw --generator.episode_length=40",
    ),
    (
        "metaworld --mix noisy_0.3,random --cameras corner2 gripperPOV --out /d/mw",
        "--generator.type=metaworld --generator.mix=[noisy_0.3,random] "
        "--generator.cameras=[corner2,gripperPOV] --output.root=/d/mw",
    ),
    (
        "pointmaze --maze medium --n-expert 5 --n-imperfect 100 --episode-length 150 --out /d/pm",
        "--generator.type=pointmaze --generator.maze=medium --generator.n_expert=5 "
        "--generator.n_imperfect=100 --generator.episode_length=150 --output.root=/d/pm",
    ),
    (
        "toy-reach --out /d/toy --image-size 48 --force",
        "--generator.type=toy-reach --output.root=/d/toy --generator.image_size=48 --output.force=true",
    ),
    ("--out /d/pm pointmaze --maze large", "--generator.type=pointmaze --generator.maze=large --out=/d/pm"),
]


@pytest.mark.parametrize("old, new", SAME_CONFIGS)
def test_old_spellings_parse_to_the_same_config_as_the_tree(old, new):
    a, b = config_from_args(old.split()), config_from_args(new.split())
    assert (a.output, a.seed, a.generator.type) == (b.output, b.seed, b.generator.type)
    assert a.generator.generator_config(a.seed) == b.generator.generator_config(b.seed)


def test_old_metaworld_command_gives_the_generator_config_it_gave():
    config = config_from_args(
        "metaworld --task pick-place-v3 --n-expert 10 --mix cloned --image-size 0 --out /d".split()
    )
    data = config.generator.generator_config(config.seed)
    assert data == dataclasses.replace(
        MetaWorldDataConfig(), n_expert=10, mix=("bc_rollout", "demo"), image_size=0
    )
    cams = config_from_args("metaworld --cameras corner2,gripperPOV --out /d".split())
    assert cams.generator.generator_config(0).cameras == ("corner2", "gripperPOV")


@pytest.mark.parametrize(
    "tree, generator",
    [
        (ToyReachGenerator, ToyReachConfig),
        (MetaWorldGenerator, MetaWorldDataConfig),
        (PointMazeGenerator, PointMazeDataConfig),
    ],
)
def test_the_tree_defaults_are_the_generators_defaults(tree, generator):
    assert tree().generator_config(seed=0) == generator()


@pytest.mark.parametrize(
    "args, words",
    [
        ("pointmaze --image-size 0 --out /d", ["--generator.image_size", "--image-size", "pointmaze takes"]),
        ("metaworld --maze umaze --out /d", ["--generator.maze", "a pointmaze setting"]),
        ("toy-reach --task push-v3 --out /d", ["--generator.task", "a metaworld setting"]),
        ("--generator.type=toy-reach --generator.mix=[random] --out /d", ["--generator.mix", "metaworld"]),
        ("pointmaze --generator.nope=1 --out /d", ["--generator.nope", "no generator has it"]),
        ("mujoco --out /d", ["unknown kind 'mujoco'", "toy-reach, metaworld, pointmaze"]),
        ("--out /d", ["--generator.type=", "make-dataset toy-reach --out DIR"]),
        ("pointmaze", ["--output.root (or --out) is required"]),
        ("pointmaze --out /d --seed -1", ["--seed must be in 0-4294967295"]),
        ("pointmaze --out /d --n-expert two", ["n_expert", "int", "make-dataset --help"]),
        ("pointmaze --out /d stray", ["unrecognized arguments: stray"]),
        ("pointmaze --out /d --config_path", ["--config_path needs a file"]),
    ],
)
def test_bad_arguments_end_in_one_line_exit_2(cli, args, words):
    with pytest.raises(SBRError):
        config_from_args(args.split())
    result = cli(["make-dataset", *args.split()])
    assert result.rc == 2, result.err
    assert "Traceback" not in result.err and len(result.err.strip().splitlines()) == 1, result.err
    for word in words:
        assert word in result.err


def test_config_file_values_sit_under_the_command_line(tmp_path):
    path = tmp_path / "sub" / "maze.yaml"
    path.parent.mkdir()
    path.write_text("generator:\n  type: pointmaze\n  maze: medium\n  n_expert: 7\noutput:\n  root: data\n")
    config = config_from_args(["--config_path", str(path), "--generator.n_expert=3", "--seed", "2"])
    assert isinstance(config.generator, PointMazeGenerator)
    assert (config.generator.maze, config.generator.n_expert, config.seed) == ("medium", 3, 2)
    assert Path(config.output.root) == path.parent / "data"  # relative to the file's folder
    old = config_from_args(["--config_path", str(path), "--n-expert", "3", "--out", "/x"])
    assert old.generator.n_expert == 3 and old.output.root == "/x"


@pytest.mark.parametrize(
    "text, words",
    [
        ("generator:\n  type: pointmaze\n  image_size: 0\n", ["unknown key 'generator.image_size'"]),
        ("generator:\n  type: pointmaze\n  n_expert: '5'\n", ["'generator.n_expert' must be an integer"]),
        ("generator:\n  type: sofa\n", ["'generator.type' must be one of toy-reach, metaworld, pointmaze"]),
        ("- 1\n", ["must hold a YAML mapping"]),
    ],
)
def test_bad_config_files_end_in_one_line_exit_2(cli, tmp_path, text, words):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    result = cli(["make-dataset", "--config_path", path, "--out", tmp_path / "x"])
    assert result.rc == 2 and "Traceback" not in result.err and len(result.err.strip().splitlines()) == 1
    for word in words:
        assert word in result.err
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("path", sorted((REPO / "configs" / "make_dataset").glob("*.yaml")), ids=str)
def test_committed_make_dataset_configs_parse(path):
    config = config_from_args(["--config_path", str(path), "--output.root=/tmp/unused"])
    assert config.generator.type in GeneratorConfig.get_known_choices()
    config.generator.generator_config(config.seed).validate()


def test_dotted_args_of_a_mapping_parse_as_the_mapping_says():
    values = {"generator": {"type": "metaworld", "mix": ["cloned"], "image_size": 0, "cameras": None}}
    args = dotted_args(values)
    assert args == ["--generator.type=metaworld", '--generator.mix=["cloned"]', "--generator.image_size=0"]
    config = config_from_args([*args, "--out", "/d"])
    assert config.generator.mix == ["cloned"] and config.generator.image_size == 0


def test_help_lists_the_kinds_and_their_fields(cli):
    result = cli(["make-dataset", "--help"])
    assert result.rc == 0
    for word in ("--generator.type", "toy-reach,metaworld,pointmaze", "--generator.maze", "--output.root"):
        assert word in result.out
