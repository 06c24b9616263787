"""Cost of retrieval at real-arm size: time, frames/s, peak memory and bytes, per phase.

Makes LeRobotDatasets of a real arm's shape (fps 30, 6-d state and action, two 480x640 cameras encoded by
LeRobot's own writer, a simple synthetic scene), then writes a retrieval-like output of each (the first
episode whole as the expert, then a segment of ~85% of every other episode) with
:func:`lerobot_sbr.datasets.writing.write_dataset`: as ranges of hard-linked source videos (the default), as
ranges of copied videos, and (on the smallest size) through LeRobot's ``add_frame`` re-encoding. Every phase
runs in its own process, so its peak RSS is its own; ``cp -r videos`` of the source is the yardstick.
Then the whole ``lerobot-sbr retrieve`` runs on each size (``--image-features scratch``, the encoder that
needs no download; a cold feature cache), and its report's ``timings_s`` give one row per phase: decode,
features, world model, search, write (``--decode-workers`` 0, and 1 on the base size).

Run (minutes on a 2-core CPU)::

    OMP_NUM_THREADS=1 .venv/bin/python -m benchmarks.real_arm_scale --out benchmarks/results/real_arm_scale.md
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from benchmarks.common import Stopwatch, cpu_name, markdown_row, markdown_rule, set_env_defaults

set_env_defaults()

FPS = 30
HEIGHT, WIDTH = 480, 640
CAMERAS = ("observation.images.front", "observation.images.wrist")
REPO = "bench/real_arm"
# name -> (episodes, frames per episode); "more episodes" and "longer episodes" grow the base one way each.
SIZES = {"base": (3, 150), "more episodes": (6, 150), "longer episodes": (3, 300)}
QUICK_SIZES = {"base": (2, 150), "more episodes": (4, 150), "longer episodes": (2, 300)}
REPEATS = 3  # the write and the cp are timed this many times (the machine is shared): the best one counts
KEEP = 0.85  # share of each non-expert episode in its segment


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _scene(camera: int, episode: int, t: int, length: int):
    """A gradient background with a disc moving along a circle (one colour scheme per camera), plus noise."""
    import numpy as np

    y, x = np.mgrid[0:HEIGHT, 0:WIDTH]
    img = np.empty((HEIGHT, WIDTH, 3), dtype=np.uint8)
    img[..., 0] = (x * 255 // WIDTH).astype(np.uint8)
    img[..., 1] = (y * 255 // HEIGHT).astype(np.uint8)
    img[..., 2] = 60 + 40 * camera + 10 * episode
    angle = 2 * np.pi * t / length + episode
    cy, cx = HEIGHT / 2 + 150 * np.sin(angle), WIDTH / 2 + 200 * np.cos(angle + camera)
    img[(y - cy) ** 2 + (x - cx) ** 2 < 40**2] = (250, 250 - 120 * camera, 30)
    # Sensor-like noise on 4x4 blocks, new every frame, so the videos have a camera's bitrate.
    noise = np.random.default_rng((camera, episode, t)).integers(-12, 13, (HEIGHT // 4, WIDTH // 4, 1))
    noise = np.repeat(np.repeat(noise, 4, axis=0), 4, axis=1)
    return np.clip(img.astype(np.int16) + noise, 0, 255).astype(np.uint8)


def make_source(root: Path, episodes: int, length: int) -> None:
    """Writes the synthetic source dataset with LeRobot's writer."""
    import numpy as np
    from lerobot.datasets import LeRobotDataset

    video = {"dtype": "video", "shape": (HEIGHT, WIDTH, 3), "names": ["height", "width", "channels"]}
    features = {
        "observation.state": {"dtype": "float32", "shape": (6,), "names": None},
        "action": {"dtype": "float32", "shape": (6,), "names": None},
        **{key: dict(video) for key in CAMERAS},
    }
    ds = LeRobotDataset.create(REPO, fps=FPS, features=features, root=root, use_videos=True)
    rng = np.random.default_rng(0)
    for ep in range(episodes):
        state = rng.normal(size=6).astype(np.float32)
        for t in range(length):
            action = rng.normal(scale=0.05, size=6).astype(np.float32)
            frame = {"observation.state": state.copy(), "action": action, "task": "pick the cube"}
            frame.update({key: _scene(c, ep, t, length) for c, key in enumerate(CAMERAS)})
            ds.add_frame(frame)
            state += action
        ds.save_episode()
    ds.finalize()


def output_episodes(source) -> list:
    """The first episode whole (expert), then ~KEEP of every other one (retrieved, weights decaying)."""
    import numpy as np

    from lerobot_sbr.datasets.writing import OutputEpisode

    out = []
    for i, ep in enumerate(source.episodes):
        n = source.episode_lengths[ep]
        if i == 0:
            start, end, kind = 0, n - 1, "expert"
        else:
            skip = round(n * (1 - KEEP))
            start, end, kind = skip // 2, n - 1 - (skip - skip // 2), "retrieved"
        m = end - start + 1
        steps = np.full(m, -1 if kind == "expert" else i, np.int64)
        weights = np.ones(m, np.float32) if kind == "expert" else np.full(m, 0.9**i, np.float32)
        out.append(OutputEpisode(source, "main", ep, start, end, steps, weights, kind))
    return out


def write_output(source_root: Path, out_root: Path, mode: str) -> tuple[int, float]:
    """Writes the output in ``mode`` (``link``, ``copy`` or ``reencode``).

    Returns:
        Its frame count and the seconds of ``write_dataset`` alone (the source is loaded before).
    """
    from lerobot_sbr.datasets.reading import load_lerobot_dataset, read_source
    from lerobot_sbr.datasets.writing import write_dataset

    source = read_source(load_lerobot_dataset(REPO, source_root))
    episodes = output_episodes(source)
    best = float("inf")
    for i in range(1 if mode == "reencode" else REPEATS):
        root = out_root if i == 0 else out_root.with_name(f"{out_root.name}_{i}")
        with Stopwatch() as clock:
            write_dataset(
                "bench/real_arm_out",
                root,
                episodes,
                source,
                progress=False,
                reencode=mode == "reencode",
                link_videos=mode == "link",
            )
        best = min(best, clock.seconds)
        if i > 0:
            shutil.rmtree(root)
    return sum(e.length for e in episodes), best


def _child(args: argparse.Namespace) -> None:
    """One phase in this process; prints its JSON result on the last line."""
    import lerobot.datasets  # noqa: F401  (imported before the baseline RSS is taken)
    import torch  # noqa: F401

    baseline = _peak_rss_mb()
    if args.phase == "retrieve":
        result = run_retrieve(Path(args.source_root), Path(args.out_root), args.workers)
        print(json.dumps(result | {"rss_mb": _peak_rss_mb(), "base_mb": baseline}))
        return
    if args.phase == "generate":
        with Stopwatch() as clock:
            make_source(Path(args.out_root), args.episodes, args.length)
        frames, seconds = args.episodes * args.length, clock.seconds
    else:
        frames, seconds = write_output(Path(args.source_root), Path(args.out_root), args.phase)
    result = {"seconds": seconds, "frames": frames, "rss_mb": _peak_rss_mb(), "base_mb": baseline}
    print(json.dumps(result))


def run_retrieve(source_root: Path, out_root: Path, workers: int) -> dict:
    """The whole `lerobot-sbr retrieve` on the source (first episode expert); its report's timings."""
    from lerobot_sbr.cli import main as sbr_main

    args = ["retrieve", "--repo-id", REPO, "--root", str(source_root), "--expert-episodes", "0"]
    args += ["--image-features", "scratch", "--cache-dir", str(out_root.with_name(out_root.name + "_cache"))]
    args += ["--wm-steps", "300", "--delta", "0.9", "--device", "cpu", "--no-progress"]
    args += ["--decode-workers", str(workers), "--output-root", str(out_root)]
    if sbr_main(args) != 0:
        raise SystemExit("retrieve failed")
    report = json.loads((out_root / "sbr_report.json").read_text())
    return {
        "timings": report["timings_s"],
        "camera_frames": report["image_features"]["cache"]["frames"],
        "frames": report["num_expert_frames"] + report["num_imperfect_frames"],
        "output_frames": report["output"]["num_frames"],
    }


def _retrieve_rows(size: str, workers: int, result: dict) -> list[list[str]]:
    timings = result["timings"]
    frames = {
        "decode": result["camera_frames"],
        "features": result["camera_frames"],
        "world_model": result["frames"],
        "search": result["frames"],
        "write": result["output_frames"],
    }
    rows = []
    for phase, count in frames.items():
        seconds = timings[phase]
        fps = f"{count / seconds:.0f}" if seconds >= 0.01 else "-"  # timings_s has ms resolution
        rows.append([size, f"retrieve, workers {workers}: {phase}", str(count), f"{seconds:.2f}", fps, "-"])
        rows[-1] += ["-", "-"]
    rss = f"{result['rss_mb']:.0f} (+{result['rss_mb'] - result['base_mb']:.0f})"
    rows.append(
        [size, f"retrieve, workers {workers}: total", str(result["frames"]), f"{timings['total']:.2f}"]
    )
    rows[-1] += [f"{result['frames'] / timings['total']:.0f}", rss, "-", "-"]
    return rows


def _run_phase(phase: str, **kwargs) -> dict:
    cmd = [sys.executable, "-m", "benchmarks.real_arm_scale", "--phase", phase]
    for name, value in kwargs.items():
        cmd += [f"--{name.replace('_', '-')}", str(value)]
    done = subprocess.run(cmd, check=True, capture_output=True, text=True, env=os.environ.copy())
    return json.loads(done.stdout.strip().splitlines()[-1])


def _new_bytes(root: Path, source_root: Path) -> tuple[int, int]:
    """Bytes under ``root``, and those of them not shared (hard-linked) with ``source_root``."""
    shared = {p.stat().st_ino for p in source_root.rglob("*") if p.is_file()}
    total = new = 0
    for p in root.rglob("*"):
        if p.is_file():
            st = p.stat()
            total += st.st_size
            new += 0 if st.st_ino in shared else st.st_size
    return total, new


def _cp_videos(source_root: Path, work: Path) -> float:
    best = float("inf")
    for _ in range(REPEATS):
        dst = work / "cp_videos"
        with Stopwatch() as clock:
            subprocess.run(["cp", "-r", str(source_root / "videos"), str(dst)], check=True)
        shutil.rmtree(dst)
        best = min(best, clock.seconds)
    return best


def _row(
    size: str, phase: str, result: dict, nbytes: tuple[int, int] | None, cp_s: float | None
) -> list[str]:
    fps = result["frames"] / result["seconds"] if result["seconds"] > 0 else float("inf")
    total = f"{nbytes[0] / 1e6:.1f} ({nbytes[1] / 1e6:.1f} new)" if nbytes else "-"
    ratio = f"{result['seconds'] / cp_s:.1f}" if cp_s else "-"
    return [
        size,
        phase,
        str(result["frames"]),
        f"{result['seconds']:.2f}",
        f"{fps:.0f}",
        f"{result['rss_mb']:.0f} (+{result['rss_mb'] - result['base_mb']:.0f})",
        total,
        ratio,
    ]


def run_size(size: str, episodes: int, length: int, work: Path, reencode: bool) -> list[list[str]]:
    """All phases of one dataset size; returns the table rows."""
    source_root = work / f"src_{episodes}x{length}"
    rows = [
        _row(
            size,
            "generate (LeRobot writer)",
            _run_phase("generate", episodes=episodes, length=length, out_root=source_root),
            None,
            None,
        )
    ]
    cp_s = _cp_videos(source_root, work)
    video_bytes = sum(p.stat().st_size for p in (source_root / "videos").rglob("*.mp4"))
    rows.append(
        [
            size,
            "cp -r videos",
            str(episodes * length),
            f"{cp_s:.3f}",
            "-",
            "-",
            f"{video_bytes / 1e6:.1f}",
            "1.0",
        ]
    )
    modes = ["link", "copy"] + (["reencode"] if reencode else [])
    for mode in modes:
        out_root = work / f"out_{mode}_{episodes}x{length}"
        result = _run_phase(mode, source_root=source_root, out_root=out_root)
        rows.append(_row(size, f"write ({mode})", result, _new_bytes(out_root, source_root), cp_s))
        shutil.rmtree(out_root)
    for workers in (0, 1) if reencode else (0,):
        out_root = work / f"retrieve_{workers}_{episodes}x{length}"
        result = _run_phase("retrieve", source_root=source_root, out_root=out_root, workers=workers)
        rows += _retrieve_rows(size, workers, result)
        shutil.rmtree(out_root)
    shutil.rmtree(source_root)
    return rows


HEADER = [
    "size",
    "phase",
    "frames",
    "seconds",
    "frames/s",
    "peak RSS MB (+ over imports)",
    "output MB",
    "÷ cp videos",
]


def main(argv: list[str] | None = None) -> None:
    """Runs every size (or, with ``--phase``, one phase in this process) and prints the markdown table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, help="markdown file to write the table to")
    parser.add_argument("--work", type=Path, help="scratch folder (default: a temporary one)")
    parser.add_argument("--no-reencode", action="store_true", help="skip the re-encoding path")
    parser.add_argument("--quick", action="store_true", help="half the episodes (same lengths)")
    parser.add_argument(
        "--phase", choices=["generate", "link", "copy", "reencode", "retrieve"], help=argparse.SUPPRESS
    )
    parser.add_argument("--workers", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--episodes", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--length", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--source-root", help=argparse.SUPPRESS)
    parser.add_argument("--out-root", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.phase:
        _child(args)
        return
    with tempfile.TemporaryDirectory(dir=args.work) as tmp:
        rows = []
        sizes = QUICK_SIZES if args.quick else SIZES
        for i, (size, (episodes, length)) in enumerate(sizes.items()):
            label = f"{size}: {episodes}×{length}"
            rows += run_size(label, episodes, length, Path(tmp), reencode=i == 0 and not args.no_reencode)
            print(f"done {label}", file=sys.stderr, flush=True)
    lines = [
        "# Retrieval at real-arm size",
        "",
        f"`python -m benchmarks.real_arm_scale`, CPU {cpu_name()} ({os.cpu_count()} cores, shared), "
        f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}{' --quick' if args.quick else ''}; "
        f"fps {FPS}, 6-d state/action, "
        f"two {HEIGHT}x{WIDTH} cameras (LeRobot's default AV1 encoding). Output: the first episode whole, "
        f"then {KEEP:.0%} of every other episode. Each phase runs in its own process; peak RSS includes "
        "~the imports (torch, LeRobot), the increase over them is in brackets. 'new' output bytes are "
        f"those not hard-linked to the source. Write and cp times: best of {REPEATS} (re-encode: one run).",
        "",
        markdown_row(HEADER),
        markdown_rule(len(HEADER)),
        *(markdown_row(r) for r in rows),
        "",
    ]
    text = "\n".join(lines)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)


if __name__ == "__main__":
    main()
