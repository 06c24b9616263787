"""The whole public G1 dataset through ``lerobot-sbr retrieve``, timed per phase (issue 29, items 6 and 10).

Prepares the public Unitree G1 teleoperation dataset (``YifanTian07/G1-policy-train``, MIT, LeRobot v2.1, 100
episodes, one 480x640 AV1 camera) from a git directory of its repository (a bare mirror works), then:

1. writes the v2.1 snapshot at HEAD (data, meta, videos) to ``WORK/v2.1``; the blobs the repository lacks
   (7 episode videos upstream) are listed and left out;
2. leaves the episodes without a video out of a v2.1 copy, ``WORK/v2.1_with_video``: LeRobot 0.6.1's
   converter needs a video for every episode (it stops with ``Number of episodes is not the same``), so
   ``--dataset.exclude_episodes`` on a converted whole dataset is not possible. The kept episodes are
   renumbered 0..n-1 in order (data ``episode_index``/``index``, ``meta/*.jsonl``, video file names; the
   videos are hard links), nothing else changes;
3. converts that copy with LeRobot's own v2.1 -> v3.0 converter, offline, into ``WORK/v2.1_with_video_v3.0``
   (the place :func:`~lerobot_sbr.datasets.format_versions.converted_root` names; the source is never
   modified);
4. runs a cold ``lerobot-sbr retrieve --image-features scratch`` (empty feature and world-model caches) and a
   ``--dry-run`` over four δ after it, in this process (:mod:`benchmarks.camera_path_speed`), and writes the
   per-phase table: decode, downsize, world model, search, write, total, and the process's CPU time.

Steps 1-3 are skipped when their folder exists. The targets (issue 29, item 6): the cold run <= 2x its
decode time, downsizing <= 0.1x decoding, the dry run <= 5 % of the cold run.

Run: ``python benchmarks/real_dataset.py --mirror GIT_DIR --work DIR [--experts 1-10] [--threads 1]
[--out benchmarks/results/real_dataset.md]``
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

if __package__ in (None, ""):  # run as a script: the repository root holds the `benchmarks` package
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import cpu_name, set_env_defaults  # noqa: E402

set_env_defaults()

logger = logging.getLogger(__name__)

REPO_ID = "local/g1"
CAMERA = "observation.images.cam_high"
EPISODE_FILE = "episode_{:06d}"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The benchmark's flags."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--mirror", type=Path, required=True, help="Git directory of G1-policy-train.")
    parser.add_argument("--work", type=Path, required=True, help="Folder for the snapshot, copy, caches.")
    parser.add_argument("--experts", default="1-10", help="Expert episodes, in the converted numbering.")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (and OMP_NUM_THREADS).")
    parser.add_argument("--extra", nargs=argparse.REMAINDER, default=[], help="More retrieve flags.")
    parser.add_argument("--out", type=Path, help="Markdown file for the table (default: print only).")
    return parser.parse_args(argv)


def write_snapshot(git_dir: Path, target: Path) -> list[str]:
    """Writes every file of ``git_dir`` at HEAD to the new folder ``target``; returns the paths whose blob the
    repository lacks (left out)."""
    listing = subprocess.run(
        ["git", f"--git-dir={git_dir}", "ls-tree", "-r", "HEAD"], capture_output=True, text=True, check=True
    ).stdout.splitlines()
    missing = []
    tmp = target.with_name(target.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    for line in listing:
        meta, path = line.split("\t", 1)
        blob = subprocess.run(
            ["git", f"--git-dir={git_dir}", "cat-file", "blob", meta.split()[2]], capture_output=True
        )
        if blob.returncode != 0:
            missing.append(path)
            continue
        (tmp / path).parent.mkdir(parents=True, exist_ok=True)
        (tmp / path).write_bytes(blob.stdout)
    tmp.rename(target)
    (target / "missing_files.json").write_text(json.dumps(missing, indent=1))
    logger.info("Wrote %s at HEAD to %s; %d files missing upstream", git_dir, target, len(missing))
    return missing


def episodes_with_video(source: Path) -> list[int]:
    """The episodes of the v2.1 dataset at ``source`` whose every camera video exists, in order."""
    info = json.loads((source / "meta" / "info.json").read_text())
    cameras = [k for k, ft in info["features"].items() if ft["dtype"] == "video"]
    episodes = [json.loads(line)["episode_index"] for line in _lines(source / "meta" / "episodes.jsonl")]
    chunk = info["chunks_size"]
    return [
        ep
        for ep in episodes
        if all(
            (
                source / info["video_path"].format(episode_chunk=ep // chunk, video_key=cam, episode_index=ep)
            ).exists()
            for cam in cameras
        )
    ]


def keep_episodes(source: Path, target: Path, keep: list[int]) -> None:
    """A v2.1 copy of ``source`` at ``target`` with only the episodes ``keep``, renumbered 0..n-1 in order.

    Rewrites each kept episode's data file (``episode_index`` and the global ``index``, contiguous again),
    its lines in ``meta/episodes.jsonl`` and ``meta/episodes_stats.jsonl`` (their ``episode_index`` and
    ``index`` statistics shifted to match), the totals in ``meta/info.json``, and hard-links its videos under
    the new names. Everything else is copied unchanged.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    info = json.loads((source / "meta" / "info.json").read_text())
    chunk = info["chunks_size"]
    cameras = [k for k, ft in info["features"].items() if ft["dtype"] == "video"]
    new_of = {old: new for new, old in enumerate(keep)}
    tmp = target.with_name(target.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    (tmp / "meta").mkdir(parents=True)
    shutil.copy2(source / "meta" / "tasks.jsonl", tmp / "meta" / "tasks.jsonl")
    for name in ("LICENSE", "README.md"):
        if (source / name).exists():
            shutil.copy2(source / name, tmp / name)
    frames = 0
    shifts = {}
    for old in keep:
        new = new_of[old]
        old_path = source / info["data_path"].format(episode_chunk=old // chunk, episode_index=old)
        table = pq.read_table(old_path)
        n = table.num_rows
        shifts[old] = frames - int(table.column("index")[0].as_py())
        for name, values in (("episode_index", [new] * n), ("index", list(range(frames, frames + n)))):
            i = table.schema.get_field_index(name)
            table = table.set_column(i, table.schema.field(i), pa.array(values, type=pa.int64()))
        new_path = tmp / info["data_path"].format(episode_chunk=new // chunk, episode_index=new)
        new_path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, new_path)
        frames += n
        for cam in cameras:
            fmt = info["video_path"]
            video = source / fmt.format(episode_chunk=old // chunk, video_key=cam, episode_index=old)
            link = tmp / fmt.format(episode_chunk=new // chunk, video_key=cam, episode_index=new)
            link.parent.mkdir(parents=True, exist_ok=True)
            os.link(video, link)
    for name in ("episodes.jsonl", "episodes_stats.jsonl"):
        rows = [json.loads(line) for line in _lines(source / "meta" / name)]
        out = []
        for row in rows:
            old = row["episode_index"]
            if old not in new_of:
                continue
            row["episode_index"] = new_of[old]
            stats = row.get("stats", {})
            if "episode_index" in stats:
                stats["episode_index"].update(min=[new_of[old]], max=[new_of[old]], mean=[float(new_of[old])])
            if "index" in stats:
                for key in ("min", "max", "mean"):
                    stats["index"][key] = [v + shifts[old] for v in stats["index"][key]]
            out.append(json.dumps(row))
        (tmp / "meta" / name).write_text("\n".join(out) + "\n")
    info.update(total_episodes=len(keep), total_frames=frames, total_videos=len(keep) * len(cameras))
    info["total_chunks"] = (len(keep) - 1) // chunk + 1
    info["splits"] = {"train": f"0:{len(keep)}"}
    (tmp / "meta" / "info.json").write_text(json.dumps(info, indent=4))
    (tmp / "source_episodes.json").write_text(json.dumps(keep))
    tmp.rename(target)
    logger.info("Kept %d episodes (%d frames) of %s in %s", len(keep), frames, source, target)


def convert(source: Path) -> Path:
    """Converts a copy of the v2.1 dataset at ``source`` with LeRobot's converter (offline) into
    :func:`~lerobot_sbr.datasets.format_versions.converted_root`; returns it."""
    from lerobot_sbr.datasets.format_versions import CONVERTER, converted_root

    target = converted_root(source)
    if (target / "meta" / "info.json").exists():
        return target
    shutil.rmtree(target, ignore_errors=True)
    shutil.copytree(source, target, copy_function=os.link)  # the converter works in place on its copy
    command = [*CONVERTER.split()[1:], f"--repo-id={REPO_ID}", f"--root={target}", "--push-to-hub=false"]
    start = time.perf_counter()
    subprocess.run([sys.executable, *command], check=True)
    shutil.rmtree(target.with_name(target.name + "_old"), ignore_errors=True)
    logger.info("Converted %s to %s in %.1f s", source, target, time.perf_counter() - start)
    return target


def _lines(path: Path) -> list[str]:
    return [line for line in path.read_text().splitlines() if line.strip()]


def main(argv: list[str] | None = None) -> None:
    """Prepares the dataset, runs the cold and the dry run, prints (and writes) the table."""
    args = parse_args(argv)
    os.environ["OMP_NUM_THREADS"] = str(args.threads)  # before torch is imported
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    import torch

    from benchmarks.camera_path_speed import DELTAS, retrieve, table, verdicts

    torch.set_num_threads(args.threads)
    args.work.mkdir(parents=True, exist_ok=True)
    snapshot, kept = args.work / "v2.1", args.work / "v2.1_with_video"
    if not snapshot.exists():
        write_snapshot(args.mirror, snapshot)
    keep = episodes_with_video(snapshot)
    total = len(_lines(snapshot / "meta" / "episodes.jsonl"))
    left_out = sorted(set(range(total)) - set(keep))
    if not kept.exists():
        keep_episodes(snapshot, kept, keep)
    start = time.perf_counter()
    root = convert(kept)
    convert_s = time.perf_counter() - start
    info = json.loads((root / "meta" / "info.json").read_text())
    run_dir = Path(tempfile.mkdtemp(prefix="real_dataset_", dir=args.work))
    try:
        base = ["--repo-id", REPO_ID, "--root", str(root), "--expert-episodes", args.experts]
        base += ["--image-features", "scratch", "--cache-dir", str(run_dir / "cache"), "--no-progress"]
        base += args.extra
        load_before = os.getloadavg()
        cold, cold_wall = retrieve([*base, "--output-root", str(run_dir / "out"), "--delta", "0.95"])
        dry, dry_wall = retrieve([*base, "--dry-run", "--delta", *DELTAS])
        load_after = os.getloadavg()
    finally:
        shutil.rmtree(run_dir, ignore_errors=True)
    from lerobot_sbr.episode_ranges import expand_ranges, parse_ranges

    experts = expand_ranges(parse_ranges(args.experts, "--experts"))
    ft = info["features"][CAMERA]
    lines = [
        "# The public G1 dataset through `lerobot-sbr retrieve` (issue 29, items 6 and 10)",
        "",
        f"Dataset: `YifanTian07/G1-policy-train` (MIT) at HEAD of `{args.mirror}`, LeRobot v2.1: {total} "
        f"episodes, {len(left_out)} without a video upstream (source episodes "
        f"{', '.join(map(str, left_out))}) left out before LeRobot's v2.1 -> v3.0 converter (it needs a "
        f"video per episode); the {len(keep)} others renumbered 0-{len(keep) - 1} in order and converted "
        f"({convert_s:.0f} s, 0 when already converted): {info['total_frames']} frames, one "
        f"{ft['shape'][0]}x{ft['shape'][1]} {ft['info']['video.codec']} camera (`{CAMERA}`), 26-d "
        f"state/action. Experts `{args.experts}` (source episodes "
        f"{', '.join(str(keep[e]) for e in experts)}).",
        "",
        f"CPU {cpu_name()}, {os.cpu_count()} cores shared with other jobs (load average "
        f"{load_before[0]:.1f} before the cold run, {load_after[0]:.1f} after the dry run); "
        f"{args.threads} torch thread(s), OMP_NUM_THREADS={args.threads}; no decode workers (the CPU "
        "default).",
        "",
        "Command: `python benchmarks/real_dataset.py "
        + " ".join(argv if argv is not None else sys.argv[1:])
        + "`",
        "",
        *table(cold, cold_wall, dry, dry_wall),
        "",
        *verdicts(cold, cold_wall, dry_wall),
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out is not None:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
