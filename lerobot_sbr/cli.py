"""The `lerobot-sbr` command line: builds the parser from each command package and dispatches."""

from __future__ import annotations

import argparse
import logging
import os
import sys

from lerobot_sbr.errors import SBRError
from lerobot_sbr.inspection.command import add_inspect_parser, inspect_command
from lerobot_sbr.retrieve.command import add_retrieve_parser, apply_config, retrieve_command
from lerobot_sbr.sim.command import add_make_dataset_parser, make_dataset_command

logger = logging.getLogger("lerobot_sbr")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of `lerobot-sbr`."""
    parser = argparse.ArgumentParser(
        prog="lerobot-sbr", description="State-based behavior retrieval for LeRobot."
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="Debug logging.")
    sub = parser.add_subparsers(dest="command", required=True)
    add_retrieve_parser(sub)
    add_make_dataset_parser(sub)
    add_inspect_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `lerobot-sbr` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    os.environ.setdefault(
        "SVT_LOG", "1"
    )  # SVT-AV1 (LeRobot's video encoder) prints banners at its default level
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s"
    )
    for noisy in ("lerobot", "datasets", "huggingface_hub", "urllib3", "fsspec"):
        logging.getLogger(noisy).setLevel(logging.WARNING if not args.verbose else logging.DEBUG)
    commands = {
        "retrieve": retrieve_command,
        "make-dataset": make_dataset_command,
        "inspect": inspect_command,
    }
    try:
        if getattr(args, "config", None):
            apply_config(args, parser, list(sys.argv[1:] if argv is None else argv))
        return commands[args.command](args)
    except SBRError as e:
        print(f"lerobot-sbr {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
