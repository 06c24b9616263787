"""The `lerobot-sbr make-dataset` subcommand: draccus parses its arguments into a
:class:`~lerobot_sbr.sim.make_dataset_config.MakeDatasetConfig` (with ``--config_path`` and command-line
overrides), then the chosen generator writes the dataset.

The old spellings (``make-dataset metaworld --task pick-place-v3 --n-expert 10 --out DIR``) are rewritten
by :func:`~lerobot_sbr.command_config.spellings.translate_argv` with this command's aliases; config files
are read and parse errors worded by the code retrieve and inspect share (:mod:`lerobot_sbr.command_config`).
The generators
(:mod:`lerobot_sbr.sim.toy_reach`, :mod:`lerobot_sbr.sim.metaworld_data`,
:mod:`lerobot_sbr.sim.pointmaze_data`) are imported when the command runs, so parsing imports neither
MetaWorld nor MuJoCo.
"""

from __future__ import annotations

import argparse
import re

from lerobot_sbr.command_config.config_file import ConfigFileKeys, read_config_file
from lerobot_sbr.command_config.parsing import CommandConfig, config_path_arg, parse_translated
from lerobot_sbr.command_config.parsing import print_help as print_tree_help
from lerobot_sbr.command_config.spellings import translate_argv
from lerobot_sbr.errors import SBRError
from lerobot_sbr.retrieve.input_errors import output_flags
from lerobot_sbr.sim.make_dataset_config import (
    ALIASES,
    PROG,
    SPELLINGS,
    GeneratorConfig,
    MakeDatasetConfig,
    MetaWorldGenerator,
    PointMazeGenerator,
    ToyReachGenerator,
    generator_fields,
)

HELP = ("-h", "--help")
EXAMPLE_FILE = "configs/make_dataset/pointmaze_umaze.yaml"
_GENERATOR_KEY = re.compile(r"--generator\.([A-Za-z_]+)(=|$)")
COMMAND = CommandConfig(
    ConfigFileKeys(
        MakeDatasetConfig,
        PROG,
        SPELLINGS,
        path_keys=("output.root",),
        example='{"generator": {"type": "pointmaze"}}',
    ),
    example_file=EXAMPLE_FILE,
)


def add_make_dataset_parser(sub) -> argparse.ArgumentParser:
    """Adds ``make-dataset`` to the `lerobot-sbr` subparsers ``sub``; its arguments go to draccus."""
    return sub.add_parser(
        "make-dataset",
        add_help=False,
        help="Generate a mixed-quality LeRobotDataset: toy-reach (no simulator), metaworld or pointmaze.",
        description="Generate a mixed-quality LeRobotDataset v3: expert episodes first, then imperfect ones.",
    )


def _kind_first(argv: list[str]) -> list[str]:
    """``argv`` with the kind (``metaworld --task ...``, the old positional spelling, anywhere that is not
    a flag's value) as ``--generator.type``.

    Raises:
        SBRError: The first argument is neither a flag nor a known kind.
    """
    kinds = GeneratorConfig.get_known_choices()
    if argv and not argv[0].startswith("-") and argv[0] not in kinds:
        raise SBRError(f"unknown kind {argv[0]!r}; choose one of {', '.join(kinds)}.")
    for i, arg in enumerate(argv):
        if arg in kinds and (i == 0 or not _takes_value(argv[i - 1])):
            return [f"--generator.type={arg}", *argv[:i], *argv[i + 1 :]]
    return argv


def _takes_value(arg: str) -> bool:
    """Whether the argument after ``arg`` is its value (a flag without ``=`` that is not a switch)."""
    if not arg.startswith("--") or "=" in arg:
        return False
    found = SPELLINGS.alias_of(arg)
    return found is None or found[1].kind != "switch"


def _chosen_kind(argv: list[str], file_values: dict | None) -> str | None:
    """The ``--generator.type`` the arguments (the last one wins) or the file give."""
    kind = ((file_values or {}).get("generator") or {}).get("type")
    for arg in argv:
        if arg.startswith("--generator.type="):
            kind = arg.split("=", 1)[1]
    return kind


def _refuse_other_kinds_fields(argv: list[str], kind: str | None) -> None:
    """A ``--generator.<field>`` that the chosen kind lacks, as one line naming the kinds that have it
    (draccus's own message names neither)."""
    if kind not in GeneratorConfig.get_known_choices():
        return  # draccus words an unknown kind
    own = set(generator_fields(kind)) | {"type"}
    for arg in argv:
        match = _GENERATOR_KEY.match(arg)
        if match is None or match.group(1) in own:
            continue
        name = match.group(1)
        owners = [k for k in GeneratorConfig.get_known_choices() if name in generator_fields(k)]
        flag = f"--generator.{name}" + (f" (--{name.replace('_', '-')})" if name in ALIASES else "")
        if owners:
            raise SBRError(
                f"{flag}: a {'/'.join(owners)} setting; {kind} does not take it ({kind} takes "
                f"{', '.join(generator_fields(kind))})."
            )
        raise SBRError(f"{flag}: no generator has it; {kind} takes {', '.join(generator_fields(kind))}.")


def config_from_args(argv: list[str]) -> MakeDatasetConfig:
    """The validated config of ``make-dataset`` arguments: command-line values win over the
    ``--config_path`` file's, which win over the defaults.

    Raises:
        SBRError: Any parse error (unknown key, another kind's field, wrong type, bad file) or invalid
            value, as one line.
    """
    path, translated = config_path_arg(translate_argv(_kind_first(list(argv)), SPELLINGS), EXAMPLE_FILE)
    values = None if path is None else read_config_file(path, COMMAND.file)
    _refuse_other_kinds_fields(translated, _chosen_kind(translated, values))
    config = parse_translated(COMMAND, translated, path, values).config
    config.validate()
    return config


def print_help() -> None:
    """draccus's ``--help``: the generator kinds with their fields, the output and the seed."""
    print_tree_help(
        COMMAND,
        "Old spellings still work: make-dataset KIND --out DIR --n-expert N --task T --mix A B ... "
        "(lerobot_sbr/sim/make_dataset_config.py lists them).",
    )


def make_dataset_command(args: argparse.Namespace) -> int:
    """Runs `lerobot-sbr make-dataset` on ``args.rest`` (the arguments after ``make-dataset``).

    Raises:
        SBRError: Bad input (the CLI turns it into exit code 2).
    """
    argv = [str(a) for a in args.rest]
    if any(a in HELP for a in argv):
        print_help()
        return 0
    with output_flags("--output.force (--force)", "--output.root (--out)"):
        return make_dataset(config_from_args(argv))


def make_dataset(config: MakeDatasetConfig) -> int:
    """Writes the dataset ``config`` describes and prints what was written."""
    generator = config.generator
    if isinstance(generator, MetaWorldGenerator):
        return make_metaworld(config)
    if isinstance(generator, PointMazeGenerator):
        return make_pointmaze(config)
    if isinstance(generator, ToyReachGenerator):
        return make_toy_reach(config)
    raise SBRError(f"--generator.type={generator.type} has no writer.")


def make_toy_reach(config: MakeDatasetConfig) -> int:
    """`lerobot-sbr make-dataset toy-reach`: writes the dataset and prints where."""
    from lerobot_sbr.sim.toy_reach import DEFAULT_REPO_ID, write_toy_reach_dataset

    data = config.generator.generator_config(config.seed)
    repo_id = config.output.repo_id or DEFAULT_REPO_ID
    root = write_toy_reach_dataset(config.output.root, data, repo_id=repo_id, force=config.output.force)
    print(f"Wrote {repo_id} to {root}: {data.n_expert} expert + {data.n_imperfect} imperfect episodes.")
    return 0


def make_metaworld(config: MakeDatasetConfig) -> int:
    """`lerobot-sbr make-dataset metaworld`: writes the dataset, prints where and the success rates."""
    import datasets

    from lerobot_sbr.sim.metaworld_data import LABELS_FILE, default_repo_id, write_metaworld_dataset

    datasets.disable_progress_bars()  # one "Map" bar per saved episode otherwise
    data = config.generator.generator_config(config.seed)
    repo_id = config.output.repo_id or default_repo_id(data.task)
    report = write_metaworld_dataset(config.output.root, data, repo_id=repo_id, force=config.output.force)
    n = data.n_expert + data.n_imperfect
    cams = "no cameras"
    if data.image_size:
        cams = f"cameras {', '.join(data.camera_names)} at {data.image_size}px"
    print(
        f"Wrote {repo_id} to {report.root}: {data.n_expert} expert + {data.n_imperfect} imperfect "
        f"episodes of {data.task} ({cams}) in {report.seconds:.0f} s ({report.seconds / n:.2f} s/episode)."
    )
    for kind, rate in report.labels["success_rate"].items():
        print(f"  {kind:<14} success {rate['successes']}/{rate['episodes']} ({100 * rate['rate']:.0f}%)")
    print(f"Labels: {report.root / LABELS_FILE}")
    return 0


def make_pointmaze(config: MakeDatasetConfig) -> int:
    """`lerobot-sbr make-dataset pointmaze`: writes the dataset, prints where and how many experts arrived."""
    import datasets

    from lerobot_sbr.sim.pointmaze_data import LABELS_FILE, write_pointmaze_dataset

    datasets.disable_progress_bars()
    data = config.generator.generator_config(config.seed)
    root, labels, seconds = write_pointmaze_dataset(
        config.output.root, data, config.output.repo_id, config.output.force
    )
    experts = [e for e in labels["episodes"] if e["kind"] == "expert"]
    reached = sum(e["first_reach"] is not None for e in experts)
    frames = sum(e["length"] for e in labels["episodes"])
    print(
        f"Wrote {data.n_expert} expert + {data.n_imperfect} random-goal episodes of the {data.maze} "
        f"maze ({frames} frames) to {root} in {seconds:.0f} s; {reached}/{len(experts)} experts reached "
        "the goal."
    )
    print(f"Labels: {root / LABELS_FILE}")
    return 0
