"""The `lerobot-sbr retrieve` command: draccus parses its arguments into a
:class:`~lerobot_sbr.retrieve.config.RetrieveConfig` (with ``--config_path`` and command-line overrides, as
LeRobot's commands do), then the pipeline runs.

The old flag spellings (``--repo-id``, ``--expert-episodes``, a flat ``--config`` file) are rewritten by
:mod:`lerobot_sbr.retrieve.legacy` first. Every parse error becomes one :class:`SBRError` line.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import tempfile
from typing import Any

import draccus

from lerobot_sbr.errors import ParameterError, SBRError
from lerobot_sbr.retrieve.config import RetrieveConfig
from lerobot_sbr.retrieve.config_file import file_legacy_keys, read_config_file
from lerobot_sbr.retrieve.legacy import translate_argv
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


def config_path_arg(
    argv: list[str], example: str = "configs/retrieve/toy_reach.json"
) -> tuple[str | None, list[str]]:
    """The ``--config_path`` value and the arguments without it (``example``: a file for the message)."""
    path, rest, i = None, [], 0
    while i < len(argv):
        arg = argv[i]
        if arg.startswith("--config_path="):
            path = arg.split("=", 1)[1]
        elif arg == "--config_path":
            if i + 1 >= len(argv):
                raise SBRError(f"--config_path needs a file, e.g. --config_path={example}.")
            path, i = argv[i + 1], i + 1
        else:
            rest.append(arg)
        i += 1
    return path, rest


def _error_line(stderr: str) -> str:
    """argparse's message (its last line, without the usage and the program name)."""
    lines = [line for line in stderr.strip().splitlines() if line.strip()]
    last = lines[-1] if lines else "cannot parse the arguments"
    return last.split(": error: ", 1)[-1]


def _engine_error(error: BaseException) -> SBRError | None:
    """The SBRError behind a draccus decoding error (the engine configs validate on construction)."""
    while error is not None:
        if isinstance(error, ParameterError):
            return SBRError(f"--search.{error.parameter}: {error}")
        if isinstance(error, SBRError):
            return error
        error = error.__cause__ or error.__context__
    return None


def _parse(argv: list[str]) -> RetrieveConfig:
    """draccus's parse of ``argv``, any error as one :class:`SBRError`."""
    return parse_tree(RetrieveConfig, argv, PROG)


def parse_tree(cls: type, argv: list[str], prog: str, file_values: dict[str, Any] | None = None) -> Any:
    """draccus's parse of dotted arguments ``argv`` into the config tree ``cls`` of the command ``prog``,
    any error as one :class:`SBRError`; ``file_values`` (a checked ``--config_path`` mapping,
    :func:`~.config_file.read_config_file`) sit under the command line's values."""
    if file_values is None:
        return _draccus_parse(cls, argv, prog)
    with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as tmp:
        json.dump(file_values, tmp)
    try:
        return _draccus_parse(cls, ["--config_path", tmp.name, *argv], prog)
    finally:
        os.unlink(tmp.name)


def _draccus_parse(cls: type, argv: list[str], prog: str) -> Any:
    stderr = io.StringIO()
    try:
        with contextlib.redirect_stderr(stderr):
            return draccus.parse(cls, args=argv, prog=prog, exit_on_error=False)
    except SystemExit:
        raise SBRError(f"{_error_line(stderr.getvalue())}; see `{prog} --help`.") from None
    except Exception as e:  # draccus raises ArgumentError, DecodingError, ParsingError, DraccusException
        found = _engine_error(e)
        if found is not None:
            raise found from e
        text = " ".join(str(e).split())
        raise SBRError(f"{text}; see `{prog} --help` for the keys and their types.") from e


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
    path, translated = config_path_arg(translate_argv(argv))
    if path is None:
        return _parse(translated), given_keys(argv)
    values = read_config_file(path)
    given = given_keys(argv, values) | file_legacy_keys(path)
    return parse_tree(RetrieveConfig, translated, PROG, values), given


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
    with contextlib.suppress(SystemExit):
        draccus.parse(RetrieveConfig, args=["--help"], prog=PROG)
    print(
        "\nOld spellings still work: --repo-id, --root, --expert-episodes, --delta, --config FILE, ... "
        "(lerobot_sbr/retrieve/legacy.py lists them)."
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
