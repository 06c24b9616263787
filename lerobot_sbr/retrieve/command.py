"""The `lerobot-sbr retrieve` command: draccus parses its arguments into a
:class:`~lerobot_sbr.retrieve.config.RetrieveConfig` (with ``--config_path`` and command-line overrides, as
LeRobot's commands do), then the pipeline runs.

The old flag spellings (``--repo-id``, ``--expert-episodes``, a flat ``--config`` file) are rewritten by
:mod:`lerobot_sbr.retrieve.legacy` first. Every parse error becomes one :class:`SBRError` line.
"""

from __future__ import annotations

import argparse
from typing import Any

from lerobot_sbr.command_config import parsing
from lerobot_sbr.command_config.parsing import CommandConfig, parse_args
from lerobot_sbr.errors import ParameterError, SBRError
from lerobot_sbr.retrieve.config import RetrieveConfig
from lerobot_sbr.retrieve.config_file import RETRIEVE_FILE, file_legacy_keys
from lerobot_sbr.retrieve.unused_flags import given_keys, warn_unused_flags

PROG = "lerobot-sbr retrieve"
HELP = ("-h", "--help")


def add_retrieve_parser(sub) -> argparse.ArgumentParser:
    """Adds ``retrieve`` to the `lerobot-sbr` subparsers ``sub``; its arguments go to draccus."""
    return sub.add_parser(
        "retrieve",
        add_help=False,
        help="Retrieve useful segments of imperfect episodes and write a new LeRobotDataset.",
        description="State-based behavior retrieval: train a world model on all episodes, search backward "
        "from the expert states through the imperfect episodes, and write the expert episodes plus the "
        "retrieved segments (with per-frame weights) as a new LeRobotDataset v3.",
    )


def _engine_error(error: BaseException) -> SBRError | None:
    """The SBRError behind a draccus decoding error (the engine configs validate on construction)."""
    while error is not None:
        if isinstance(error, ParameterError):
            return SBRError(f"--search.{error.parameter}: {error}")
        if isinstance(error, SBRError):
            return error
        error = error.__cause__ or error.__context__
    return None


RETRIEVE = CommandConfig(RETRIEVE_FILE, _engine_error, example_file="configs/retrieve/toy_reach.json")


def parse_config(argv: list[str]) -> RetrieveConfig:
    """The config of ``retrieve`` arguments: command-line values win over the ``--config_path`` file's,
    which win over the defaults.

    Raises:
        SBRError: Any parse error (unknown key, wrong type, bad file), as one line.
    """
    return parse_config_and_keys(argv)[0]


def parse_config_and_keys(argv: list[str]) -> tuple[RetrieveConfig, set[str]]:
    """:func:`parse_config`, and the dotted keys the arguments and the ``--config_path`` file give (in
    either spelling; :func:`~.unused_flags.given_keys`)."""
    argv = list(argv)
    parsed = parse_args(RETRIEVE, argv)
    if parsed.file is None:
        return parsed.config, given_keys(argv)
    return parsed.config, given_keys(argv, parsed.file_values) | file_legacy_keys(parsed.file)


def config_from_args(argv: list[str]) -> RetrieveConfig:
    """The validated config of ``retrieve`` arguments; a key given that does nothing with it is warned
    about (:mod:`.unused_flags`).

    Raises:
        SBRError: Any parse error or invalid value, as one line.
    """
    config, given = parse_config_and_keys(argv)
    config.validate()
    warn_unused_flags(config, given)
    return config


def print_help() -> None:
    """draccus's ``--help``: every group and choice, with the field comments."""
    parsing.print_help(
        RETRIEVE,
        "Old spellings still work: --repo-id, --root, --expert-episodes, --delta, --config FILE, ... "
        "(lerobot_sbr/retrieve/legacy.py lists them).",
    )


def retrieve_command(args: argparse.Namespace) -> int:
    """Runs `lerobot-sbr retrieve` on ``args.rest`` (the arguments after ``retrieve``) and prints its
    summary.

    Raises:
        SBRError: Bad input (the CLI turns it into exit code 2).
    """
    from lerobot_sbr.progress import quiet_progress
    from lerobot_sbr.retrieve.pipeline import run_retrieve
    from lerobot_sbr.retrieve.summary import summary_lines

    argv: list[Any] = [str(a) for a in args.rest]
    if any(a in HELP for a in argv):
        print_help()
        return 0
    config = config_from_args(argv)
    with quiet_progress(not config.output.progress):
        outcome = run_retrieve(config)
    if outcome is None:  # a process of a launched group other than 0: its features are in the cache
        return 0
    print("\n".join(summary_lines(outcome)), flush=True)
    if outcome.push_error:
        raise SBRError(outcome.push_error)
    return 0
