"""Camera-feature extraction throughput: whole pipeline vs the bare encoder forward, and a warm-cache re-run.

Builds a toy-reach LeRobotDataset with one video camera, writes random R3M-18 weights in the hub layout (the
speed does not depend on the values), then measures in one run:

- extraction: ``camera_features`` with an empty cache (decode + resize + normalise + encode), frames/s;
- bare forward: the same encoder on the same frames, already decoded and in memory, same batch size;
- warm re-run: ``camera_features`` again, served from the cache.

Targets: extraction >= 0.8x bare forward; warm re-run < 5% of the cold one.

Run: ``OMP_NUM_THREADS=2 python benchmarks/embedding_throughput.py [--episodes 10] [--image-size 96]``

On a GPU machine (the prepared device check of issue 16; decoding in 4 DataLoader workers, fp16 autocast)::

    python benchmarks/embedding_throughput.py --device cuda --decode-workers 4 --image-size 480 --episodes 20
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

if __package__ in (None, ""):  # run as a script: the repository root holds the `benchmarks` package
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402
import torch  # noqa: E402
import torchvision  # noqa: E402

from benchmarks.common import Stopwatch, cpu_name  # noqa: E402

CAMERA = "observation.images.top"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The benchmark's flags."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--episodes", type=int, default=10, help="Episodes of 60 frames.")
    parser.add_argument("--image-size", type=int, default=96)
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--decode-workers", type=int, default=None, help="Default: 0 on CPU, up to 4 on GPU.")
    parser.add_argument("--kind", default="r3m18", choices=["r3m18", "scratch"])
    return parser.parse_args(argv)


def write_inputs(work: Path, args: argparse.Namespace) -> tuple[Path, Path]:
    """The toy-reach dataset with one video camera and random R3M-18 weights in the hub layout."""
    from lerobot_sbr.sim.toy_reach import ToyReachConfig, write_toy_reach_dataset

    root = write_toy_reach_dataset(
        work / "toy", ToyReachConfig(n_expert=2, n_imperfect=args.episodes - 2, image_size=args.image_size)
    )
    weights = work / "r3m18.bin"
    net = torchvision.models.resnet18(weights=None)
    torch.save({f"convnet.{k}": v for k, v in net.state_dict().items() if not k.startswith("fc.")}, weights)
    return root, weights


def time_extraction(source, args: argparse.Namespace, weights: Path, cache_dir: Path):
    """Seconds of one ``camera_features`` call (the whole pipeline, through the cache) and its result."""
    from lerobot_sbr.datasets.camera_features import ImageFeatureOptions, camera_features

    options = ImageFeatureOptions(
        kind=args.kind,
        r3m_weights=str(weights),
        cache_dir=str(cache_dir),
        device=args.device,
        batch_size=args.batch_size,
        decode_workers=args.decode_workers,
        progress=False,
    )
    with Stopwatch() as watch:
        features = camera_features(source, options)
    return watch.seconds, features


def time_bare_forward(frames: torch.Tensor, weights: Path, args: argparse.Namespace) -> float:
    """Seconds of the R3M encoder's forward passes over ``frames`` (decoded, in memory), after a warm-up."""
    from lerobot_sbr.frozen_encoders import load_r3m

    encoder = load_r3m("r3m18", str(weights)).to(args.device)
    with torch.no_grad():
        encoder(frames[: args.batch_size].to(args.device).float())  # warm-up
        with Stopwatch() as watch:
            for i in range(0, len(frames), args.batch_size):
                encoder(frames[i : i + args.batch_size].to(args.device).float())
    return watch.seconds


def print_report(
    args: argparse.Namespace, n: int, cold: float, warm: float, bare: float, stats: dict
) -> None:
    """The markdown report: machine, data, and the three measurements against their targets.

    Args:
        args: The flags.
        n: Frames in the dataset.
        cold: Seconds of the extraction with an empty cache.
        warm: Seconds of the re-run from the cache.
        bare: Seconds of the encoder's forward passes alone (NaN for ``scratch``).
        stats: What the cold extraction took (``decode_s``, ``encode_s``).
    """
    print(f"## Camera-feature extraction ({args.kind})\n")
    print(
        f"- machine: {cpu_name()}, torch {torch.__version__}, "
        f"torch.set_num_threads({args.threads}), device {args.device}"
    )
    print(
        f"- data: {n} frames of {args.image_size}x{args.image_size} AV1 video, batch {args.batch_size}; "
        f"decode {stats.get('decode_s', 0):.2f} s (waited {stats.get('decode_wait_s', 0):.2f} s), "
        f"encode {stats.get('encode_s', 0):.2f} s of the cold run, decode workers {args.decode_workers}\n"
    )
    print("| measurement | seconds | frames/s | ratio | target |")
    print("|---|---:|---:|---:|---|")
    if args.kind == "r3m18":
        print(f"| bare encoder forward (frames in memory) | {bare:.2f} | {n / bare:.1f} | 1.00 | |")
    ratio = (n / cold) / (n / bare) if bare == bare else float("nan")
    print(
        f"| extraction, cold cache (decode+resize+normalise+encode) | {cold:.2f} | {n / cold:.1f} | "
        f"{ratio:.2f} | >= 0.8 |"
    )
    print(f"| re-run, warm cache | {warm:.3f} | {n / warm:.0f} | {warm / cold:.3f} of cold | < 0.05 |")


def main(argv: list[str] | None = None) -> None:
    """Builds the inputs; measures the cold extraction, the warm re-run and the bare forward; prints them."""
    args = parse_args(argv)
    torch.set_num_threads(args.threads)

    from lerobot_sbr.datasets.camera_frames import iter_source_frames
    from lerobot_sbr.datasets.reading import load_lerobot_dataset, read_source

    work = Path(tempfile.mkdtemp(prefix="sbr_embed_bench_"))
    try:
        root, weights = write_inputs(work, args)
        source = read_source(load_lerobot_dataset("lerobot_sbr/toy_reach", root))
        n = len(source.episode_index)
        cold, cold_features = time_extraction(source, args, weights, work / "cache")
        warm, warm_features = time_extraction(source, args, weights, work / "cache")
        bare = float("nan")
        if args.kind == "r3m18":
            bare = time_bare_forward(torch.cat(list(iter_source_frames(source, CAMERA))), weights, args)
        print_report(args, n, cold, warm, bare, cold_features.stats)
        print(f"\nwarm run: {warm_features.stats}")
        np.testing.assert_equal(warm_features.stats.get("cache_misses", 0), 0)
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
