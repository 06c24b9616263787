"""Parsing a command's arguments into its draccus config tree, as LeRobot's commands do, with every error as
one :class:`SBRError` line (the CLI makes it exit code 2).

The old spellings are rewritten first (:mod:`.spellings`); a ``--config_path`` file is read and type-checked
(:mod:`.config_file`) and the command line overrides it.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import draccus

from lerobot_sbr.command_config.config_file import ConfigFileKeys, read_config_file
from lerobot_sbr.command_config.spellings import translate_argv
from lerobot_sbr.errors import SBRError


@dataclass(frozen=True)
class Parsed:
    """A parsed command line.

    Attributes:
        config: The config tree.
        file: The ``--config_path`` file, if one was given.
        file_values: Its nested, checked values.
    """

    config: Any
    file: Path | None = None
    file_values: dict[str, Any] | None = None


def _cause_error(error: BaseException) -> SBRError | None:
    """The SBRError behind a draccus decoding error (configs that validate on construction raise one)."""
    while error is not None:
        if isinstance(error, SBRError):
            return error
        error = error.__cause__ or error.__context__
    return None


@dataclass(frozen=True)
class CommandConfig:
    """What parsing one command's arguments needs.

    Attributes:
        file: Its config tree's root dataclass, its name and old spellings (:class:`ConfigFileKeys`).
        error_of: The SBRError behind a draccus error, if any (default: the first SBRError among its
            causes).
        example_file: A config file of the command, for the message of a ``--config_path`` without one.
    """

    file: ConfigFileKeys
    error_of: Callable[[BaseException], SBRError | None] = _cause_error
    example_file: str = "config.json"

    @property
    def prog(self) -> str:
        """The command, e.g. ``lerobot-sbr retrieve``."""
        return self.file.prog


def config_path_arg(argv: list[str], example: str = "config.json") -> tuple[str | None, list[str]]:
    """The ``--config_path`` value and the arguments without it.

    Raises:
        SBRError: ``--config_path`` without its file.
    """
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


def draccus_parse(command: CommandConfig, argv: list[str]) -> Any:
    """draccus's parse of (already translated) ``argv``, any error as one :class:`SBRError`."""
    prog = command.prog
    stderr = io.StringIO()
    try:
        with contextlib.redirect_stderr(stderr):
            return draccus.parse(command.file.cls, args=argv, prog=prog, exit_on_error=False)
    except SystemExit:
        raise SBRError(f"{_error_line(stderr.getvalue())}; see `{prog} --help`.") from None
    except Exception as e:  # draccus raises ArgumentError, DecodingError, ParsingError, DraccusException
        found = command.error_of(e)
        if found is not None:
            raise found from e
        text = " ".join(str(e).split())
        raise SBRError(f"{text}; see `{prog} --help` for the keys and their types.") from e


def parse_args(command: CommandConfig, argv: list[str]) -> Parsed:
    """The config of a command's arguments: command-line values win over the ``--config_path`` file's,
    which win over the defaults. Old spellings are rewritten first.

    Raises:
        SBRError: Any parse error (unknown key, wrong type, bad file), as one line.
    """
    path, translated = config_path_arg(
        translate_argv(list(argv), command.file.spellings), command.example_file
    )
    values = None if path is None else read_config_file(path, command.file)
    return parse_translated(command, translated, path, values)


def parse_translated(
    command: CommandConfig, translated: list[str], path: str | None, values: dict[str, Any] | None
) -> Parsed:
    """The config of already translated arguments and the checked values of their ``--config_path`` file
    (``path``; None for none), for a command that checks both before draccus parses them.

    Raises:
        SBRError: Any parse error, as one line.
    """
    if path is None:
        return Parsed(draccus_parse(command, translated))
    with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as tmp:
        json.dump(values, tmp)
    try:
        return Parsed(draccus_parse(command, ["--config_path", tmp.name, *translated]), Path(path), values)
    finally:
        os.unlink(tmp.name)


def print_help(command: CommandConfig, old_spellings: str) -> None:
    """draccus's ``--help`` (every group and choice, with the field comments), then ``old_spellings``."""
    with contextlib.suppress(SystemExit):
        draccus.parse(command.file.cls, args=["--help"], prog=command.prog)
    print(f"\n{old_spellings}")
