"""The `lerobot-sbr inspect` command: draccus parses its arguments into an
:class:`~lerobot_sbr.inspection.config.InspectConfig` (with ``--config_path`` and command-line overrides, as
`retrieve` does), then the recording is logged (Rerun is imported when it runs).

The old spellings (``inspect OUTPUT --episodes 0-5 --save tea.rrd``) are rewritten by
:mod:`lerobot_sbr.inspection.spellings` first. Every parse error becomes one :class:`SBRError` line.
"""

from __future__ import annotations

import argparse

from lerobot_sbr.command_config import parsing
from lerobot_sbr.command_config.config_file import ConfigFileKeys
from lerobot_sbr.command_config.parsing import CommandConfig, parse_args
from lerobot_sbr.inspection.config import InspectConfig
from lerobot_sbr.inspection.spellings import SPELLINGS

PROG = "lerobot-sbr inspect"
HELP = ("-h", "--help")
# Keys that hold a folder: relative to the --config_path file's folder.
PATH_KEYS = ("dataset.root", "dataset.source_root", "dataset.expert_root", "dataset.prior_roots")
INSPECT = CommandConfig(
    ConfigFileKeys(
        InspectConfig,
        PROG,
        SPELLINGS,
        PATH_KEYS,
        file_or_repo_keys=("dataset.path",),
        example='{"dataset": {"path": "outputs/pour_tea_sbr"}, "viewer": {"type": "save", "path": "x.rrd"}}',
    ),
    example_file="inspect.yaml",
)


def add_inspect_parser(sub) -> argparse.ArgumentParser:
    """Adds ``inspect`` to the `lerobot-sbr` subparsers ``sub``; its arguments go to draccus."""
    return sub.add_parser(
        "inspect",
        add_help=False,
        help="Show what `retrieve` kept and why, in Rerun (file, local viewer or web viewer).",
        description="Log a retrieval output to Rerun: per source episode, on its own timelines "
        "(<episode>/frame and <episode>/time), every camera frame (JPEG), proprio and action, F per "
        "retrieval step with the δ line, each frame's step and weight, the retrieved segments as labelled "
        "ranges, and a 2-D map of the latents of every frame with the current frame highlighted. Reads "
        "sbr_report.json, sbr_frames.npz and the source dataset; recomputes nothing, loads no model.",
    )


def config_from_args(argv: list[str]) -> InspectConfig:
    """The validated config of ``inspect`` arguments (old spellings, dotted keys, ``--config_path``).

    Raises:
        SBRError: Any parse error or invalid value, as one line.
    """
    config = parse_args(INSPECT, [str(a) for a in argv]).config
    config.validate()
    return config


def print_help() -> None:
    """draccus's ``--help``: every group and viewer, with the field comments."""
    parsing.print_help(
        INSPECT,
        "Usage: lerobot-sbr inspect OUTPUT [options]. Old spellings still work: --episodes, --save FILE.rrd, "
        "--spawn, --serve, --port, --grpc-port, --latent-map, --jpeg-quality, --source-root, --expert-root, "
        "--prior-root (lerobot_sbr/inspection/spellings.py lists them).",
    )


def inspect_command(args: argparse.Namespace) -> int:
    """Runs `lerobot-sbr inspect` on ``args.rest`` (the arguments after ``inspect``) and prints its summary.

    Raises:
        SBRError: Bad input (the CLI turns it into exit code 2).
    """
    from lerobot_sbr.inspection.recording import run_inspect

    argv = [str(a) for a in args.rest]
    if any(a in HELP for a in argv):
        print_help()
        return 0
    result = run_inspect(config_from_args(argv))
    print("\n".join(result.lines()), flush=True)
    result.wait()
    return 0
