"""The `lerobot-sbr` command line: builds the parser from each command package and dispatches."""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager

from lerobot_sbr.datasets.private_cache import make_private_cache_dir
from lerobot_sbr.editing.command import add_add_sbr_columns_parser, add_sbr_columns_command
from lerobot_sbr.errors import SBRError
from lerobot_sbr.inspection.command import add_inspect_parser, inspect_command
from lerobot_sbr.progress import quiet_progress
from lerobot_sbr.retrieve.command import add_retrieve_parser, retrieve_command
from lerobot_sbr.sim.command import add_make_dataset_parser, make_dataset_command

logger = logging.getLogger("lerobot_sbr")

# Subcommand -> (adds its parser to the subparsers, runs it on the parsed arguments), in --help order.
COMMANDS = {
    "retrieve": (add_retrieve_parser, retrieve_command),
    "make-dataset": (add_make_dataset_parser, make_dataset_command),
    "inspect": (add_inspect_parser, inspect_command),
    "add-sbr-columns": (add_add_sbr_columns_parser, add_sbr_columns_command),
}
NOISY_LOGGERS = ("lerobot", "datasets", "huggingface_hub", "urllib3", "fsspec")
# Subcommands whose arguments draccus parses (their own command modules), not argparse.
DRACCUS_COMMANDS = ("retrieve", "make-dataset", "inspect")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of `lerobot-sbr`."""
    parser = argparse.ArgumentParser(
        prog="lerobot-sbr", description="State-based behavior retrieval for LeRobot.", allow_abbrev=False
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="Debug logging.")
    sub = parser.add_subparsers(dest="command", required=True)
    for add_parser, _ in COMMANDS.values():
        add_parser(sub)
    return parser


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so that the same cleanup runs (staging folders removed)."""


def _raise_terminated(signum, frame) -> None:
    raise Terminated()


@contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """Turns SIGTERM into :class:`Terminated` while a command runs (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextmanager
def _private_datasets_cache() -> Iterator[None]:
    """Points the `datasets` cache at a temporary folder for the run and removes it after.

    LeRobot loads local parquet files with ``datasets.Dataset.from_parquet``, which writes an Arrow copy
    of them under ``~/.cache/huggingface/datasets`` on every run (and never removes it).
    """
    import datasets.config

    previous = datasets.config.HF_DATASETS_CACHE
    folder = make_private_cache_dir()  # removes those of killed runs first
    datasets.config.HF_DATASETS_CACHE = folder
    try:
        yield
    finally:
        datasets.config.HF_DATASETS_CACHE = previous
        shutil.rmtree(folder, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `lerobot-sbr` console script.

    Returns:
        0; 2 for bad input (one message on stderr); 130 on Ctrl-C, 143 on SIGTERM (staging removed).
    """
    parser = build_parser()
    args, rest = parser.parse_known_args(argv)
    if args.command in DRACCUS_COMMANDS:
        args.rest = rest
    elif rest:
        parser.error(f"unrecognized arguments: {' '.join(rest)}")
    os.environ.setdefault(
        "SVT_LOG", "1"
    )  # SVT-AV1 (LeRobot's video encoder) prints banners at its default level
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s"
    )
    for noisy in NOISY_LOGGERS:
        logging.getLogger(noisy).setLevel(logging.DEBUG if args.verbose else logging.WARNING)
    _, run = COMMANDS[args.command]
    try:
        with (
            _sigterm_as_interrupt(),
            _private_datasets_cache(),
            quiet_progress(getattr(args, "no_progress", False)),
        ):
            return run(args)
    except SBRError as e:
        print(f"lerobot-sbr {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        what = "terminated" if isinstance(e, Terminated) else "interrupted"
        done = "; nothing written" if args.command == "retrieve" else ""
        print(f"lerobot-sbr {args.command}: {what}{done}.", file=sys.stderr)
        return 128 + (signal.SIGTERM if isinstance(e, Terminated) else signal.SIGINT)


if __name__ == "__main__":
    sys.exit(main())
