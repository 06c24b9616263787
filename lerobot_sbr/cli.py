"""The `lerobot-sbr` command line: builds the parser from each command package and dispatches."""

from __future__ import annotations

import argparse
import logging
import os
import sys

from lerobot_sbr.errors import SBRError
from lerobot_sbr.inspection.command import add_inspect_parser, inspect_command
from lerobot_sbr.retrieve.command import add_retrieve_parser, retrieve_command
from lerobot_sbr.sim.command import add_make_dataset_parser, make_dataset_command

logger = logging.getLogger("lerobot_sbr")

# Subcommand -> (adds its parser to the subparsers, runs it on the parsed arguments), in --help order.
COMMANDS = {
    "retrieve": (add_retrieve_parser, retrieve_command),
    "make-dataset": (add_make_dataset_parser, make_dataset_command),
    "inspect": (add_inspect_parser, inspect_command),
}
NOISY_LOGGERS = ("lerobot", "datasets", "huggingface_hub", "urllib3", "fsspec")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of `lerobot-sbr`."""
    parser = argparse.ArgumentParser(
        prog="lerobot-sbr", description="State-based behavior retrieval for LeRobot."
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="Debug logging.")
    sub = parser.add_subparsers(dest="command", required=True)
    for add_parser, _ in COMMANDS.values():
        add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `lerobot-sbr` console script."""
    args = build_parser().parse_args(argv)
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
        return run(args)
    except SBRError as e:
        print(f"lerobot-sbr {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
