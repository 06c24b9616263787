"""Camera path speed (issue 29, item 6): a cold ``--image-features scratch`` run per phase, then a 4-δ
``--dry-run`` after it.

Writes a toy-reach LeRobotDataset with one rendered video camera (``--episodes`` x 60 frames at
``--image-size``), or uses ``--root``/``--repo-id`` of an existing camera dataset, then runs in this process:

1. a cold ``lerobot-sbr retrieve --image-features scratch`` (empty feature and world-model caches): decode,
   downsize (the scratch frames' resize), world model, search, write, total;
2. ``--dry-run`` with four δ on the same inputs: it should find the features and the world model cached.

Targets: the cold run <= 2x its decode time; the dry run <= 5 % of the cold run.

Run: ``python benchmarks/camera_path_speed.py [--episodes 50] [--image-size 480] [--threads 1]
[--out benchmarks/results/camera_path_speed.md]``
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

if __package__ in (None, ""):  # run as a script: the repository root holds the `benchmarks` package
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import cpu_name, markdown_row, markdown_rule, set_env_defaults  # noqa: E402

set_env_defaults()

DELTAS = ["0.9", "0.95", "0.98", "0.99"]
PHASES = ("decode", "downsize", "world_model", "search", "write")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The benchmark's flags."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--episodes", type=int, default=50, help="Toy-reach episodes of 60 frames.")
    parser.add_argument("--image-size", type=int, default=480, help="Side of the rendered camera.")
    parser.add_argument("--root", help="An existing camera dataset instead of the toy one.")
    parser.add_argument("--repo-id", default="lerobot_sbr/toy_reach")
    parser.add_argument("--expert-episodes", default="0-9")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (and OMP_NUM_THREADS).")
    parser.add_argument("--extra", nargs=argparse.REMAINDER, default=[], help="More retrieve flags.")
    parser.add_argument("--out", help="Markdown file for the table (default: print only).")
    return parser.parse_args(argv)


def write_dataset(work: Path, args: argparse.Namespace) -> Path:
    """The toy-reach dataset with one video camera ``observation.images.top``."""
    from lerobot_sbr.sim.toy_reach import ToyReachConfig, write_toy_reach_dataset

    config = ToyReachConfig(n_expert=10, n_imperfect=args.episodes - 10, image_size=args.image_size)
    return write_toy_reach_dataset(work / "toy", config, repo_id=args.repo_id)


def retrieve(flags: list[str]) -> tuple[dict, float]:
    """One ``lerobot-sbr retrieve`` in this process: its per-phase timings (and ``cpu``, the process's CPU
    seconds) and its wall time."""
    from lerobot_sbr.retrieve.command import config_from_args
    from lerobot_sbr.retrieve.pipeline import run_retrieve

    start, cpu = time.perf_counter(), os.times()
    outcome = run_retrieve(config_from_args([str(flag) for flag in flags]))
    wall, cpu_end = time.perf_counter() - start, os.times()
    timings = dict(outcome.report["timings_s"])
    # This process's CPU time (user + system, every thread): on a shared machine the wall times also hold
    # the time other jobs had the cores.
    timings["cpu"] = cpu_end.user - cpu.user + cpu_end.system - cpu.system
    timings["downsize"] = timings.pop("features", 0.0)  # scratch features are the downsized frames
    training = outcome.report["world_model_training"] or {}
    timings["world_model_cached"] = training.get("cached")
    return timings, wall


def table(cold: dict, cold_wall: float, dry: dict, dry_wall: float) -> list[str]:
    """The markdown table: one row per run, wall seconds per phase, total wall time, the process's CPU
    time."""
    rows = [
        markdown_row(["run", *[f"{p} s" for p in PHASES], "total s", "CPU s", "world model cached"]),
        markdown_rule(len(PHASES) + 4),
    ]
    for name, timings, wall in (("cold scratch run", cold, cold_wall), ("4-δ dry run", dry, dry_wall)):
        cells = [f"{timings.get(p, 0.0):.2f}" for p in PHASES]
        cpu = f"{timings['cpu']:.2f}"
        rows.append(markdown_row([name, *cells, f"{wall:.2f}", cpu, str(timings["world_model_cached"])]))
    return rows


def verdicts(cold: dict, cold_wall: float, dry_wall: float) -> list[str]:
    """The targets of item 6, met or missed, with the measured ratios."""
    decode = max(cold.get("decode", 0.0), 1e-9)
    lines = [
        f"- cold run / decode = {cold_wall / decode:.2f} (target <= 2): "
        f"{'met' if cold_wall <= 2 * decode else 'missed'}",
        f"- downsize / decode = {cold.get('downsize', 0.0) / decode:.3f} (target <= 0.1): "
        f"{'met' if cold.get('downsize', 0.0) <= 0.1 * decode else 'missed'}",
        f"- 4-δ dry run / cold run = {dry_wall / cold_wall:.3f} (target <= 0.05): "
        f"{'met' if dry_wall <= 0.05 * cold_wall else 'missed'}",
    ]
    return lines


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    os.environ["OMP_NUM_THREADS"] = str(args.threads)  # before torch is imported
    import torch

    torch.set_num_threads(args.threads)
    work = Path(tempfile.mkdtemp(prefix="camera_path_speed_"))
    try:
        t0 = time.perf_counter()
        root = Path(args.root) if args.root else write_dataset(work, args)
        print(f"dataset at {root} ({time.perf_counter() - t0:.1f} s to write)", flush=True)
        base = ["--repo-id", args.repo_id, "--root", str(root), "--expert-episodes", args.expert_episodes]
        base += ["--image-features", "scratch", "--cache-dir", str(work / "cache"), "--no-progress"]
        base += args.extra
        load = os.getloadavg()
        cold, cold_wall = retrieve([*base, "--output-root", str(work / "out"), "--delta", "0.95"])
        dry, dry_wall = retrieve([*base, "--dry-run", "--delta", *DELTAS])
        frames = _frames(root)
        lines = [
            "# Camera path speed (issue 29, item 6)",
            "",
            f"Dataset: {'toy-reach, ' + str(args.image_size) + ' px' if not args.root else root}, "
            f"{frames} frames; CPU {cpu_name()}, {os.cpu_count()} cores shared with other jobs (load average "
            f"{load[0]:.1f} before the cold run, {os.getloadavg()[0]:.1f} after the dry run), {args.threads} "
            f"torch thread(s), OMP_NUM_THREADS={args.threads}.",
            "",
            "Command: `python benchmarks/camera_path_speed.py "
            + " ".join(argv if argv is not None else sys.argv[1:])
            + "`",
            "",
            *table(cold, cold_wall, dry, dry_wall),
            "",
            *verdicts(cold, cold_wall, dry_wall),
        ]
        print("\n".join(lines))
        if args.out:
            Path(args.out).write_text("\n".join(lines) + "\n")
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _frames(root: Path) -> int:
    import json

    return int(json.loads((root / "meta" / "info.json").read_text())["total_frames"])


if __name__ == "__main__":
    main()
