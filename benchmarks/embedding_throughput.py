"""Camera-feature extraction throughput: whole pipeline vs the bare encoder forward, and a warm-cache re-run.

Builds a toy-reach LeRobotDataset with one video camera, writes random R3M-18 weights in the hub layout (the
speed does not depend on the values), then measures in one run:

- extraction: ``camera_arrays`` with an empty cache (decode + resize + normalise + encode), frames/s;
- bare forward: the same encoder on the same frames, already decoded and in memory, same batch size;
- warm re-run: ``camera_arrays`` again, served from the cache.

Targets: extraction >= 0.8x bare forward; warm re-run < 5% of the cold one.

Run: ``OMP_NUM_THREADS=2 python benchmarks/embedding_throughput.py [--episodes 10] [--image-size 96]``
"""

from __future__ import annotations

import argparse
import platform
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import torchvision


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--episodes", type=int, default=10, help="Episodes of 60 frames.")
    parser.add_argument("--image-size", type=int, default=96)
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--kind", default="r3m18", choices=["r3m18", "scratch"])
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    from lerobot_sbr.datasets.camera_features import ImageFeatureOptions, camera_arrays
    from lerobot_sbr.datasets.camera_frames import iter_episode_frames
    from lerobot_sbr.datasets.reading import load_lerobot_dataset, read_source
    from lerobot_sbr.frozen_encoders import load_r3m
    from lerobot_sbr.sim.toy_reach import ToyReachConfig, write_toy_reach_dataset

    work = Path(tempfile.mkdtemp(prefix="sbr_embed_bench_"))
    try:
        root = write_toy_reach_dataset(
            work / "toy",
            ToyReachConfig(n_expert=2, n_imperfect=args.episodes - 2, image_size=args.image_size),
        )
        weights = work / "r3m18.bin"
        net = torchvision.models.resnet18(weights=None)
        torch.save(
            {f"convnet.{k}": v for k, v in net.state_dict().items() if not k.startswith("fc.")}, weights
        )
        source = read_source(load_lerobot_dataset("lerobot_sbr/toy_reach", root))
        n = len(source.episode_index)

        def options() -> ImageFeatureOptions:
            return ImageFeatureOptions(
                kind=args.kind,
                r3m_weights=str(weights),
                cache_dir=str(work / "cache"),
                device=args.device,
                batch_size=args.batch_size,
                progress=False,
            )

        cold_opts = options()
        t0 = time.perf_counter()
        camera_arrays(source, cold_opts)
        cold = time.perf_counter() - t0

        warm_opts = options()
        t0 = time.perf_counter()
        camera_arrays(source, warm_opts)
        warm = time.perf_counter() - t0

        key = "observation.images.top"
        frames = torch.cat(
            [
                chunk
                for ep in source.episodes
                for chunk in iter_episode_frames(
                    source.dataset,
                    key,
                    ep,
                    slice(
                        source.row_of_episode_start[ep],
                        source.row_of_episode_start[ep] + source.episode_lengths[ep],
                    ),
                )
            ]
        )
        bare = float("nan")
        if args.kind == "r3m18":
            encoder = load_r3m("r3m18", str(weights)).to(args.device)
            with torch.no_grad():
                encoder(frames[: args.batch_size].to(args.device).float())  # warm-up
                t0 = time.perf_counter()
                for i in range(0, len(frames), args.batch_size):
                    encoder(frames[i : i + args.batch_size].to(args.device).float())
                bare = time.perf_counter() - t0

        print(f"## Camera-feature extraction ({args.kind})\n")
        print(
            f"- machine: {platform.processor() or platform.machine()}, torch {torch.__version__}, "
            f"torch.set_num_threads({args.threads}), device {args.device}"
        )
        print(
            f"- data: {n} frames of {args.image_size}x{args.image_size} AV1 video, batch {args.batch_size}; "
            f"decode {cold_opts.stats.get('decode_s', 0):.2f} s, "
            f"encode {cold_opts.stats.get('encode_s', 0):.2f} s of the cold run\n"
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
        print(f"\nwarm run: {warm_opts.stats}")
        np.testing.assert_equal(warm_opts.stats.get("cache_misses", 0), 0)
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
