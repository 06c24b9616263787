"""Speed of the ``baku_sbr`` policy next to LeRobot's ACT: training throughput and inference latency.

Both policies are built the way ``lerobot-train`` builds them (``make_policy`` on the dataset's metadata,
LeRobot's pre-processor, the policy's own AdamW preset and gradient clipping) on the same generated
LeRobotDataset: one 96x96 video camera, a 6-d proprio state, 6-d actions and an SBR weight column, with
action chunks of 10 for both (ACT's other settings are its defaults; no pretrained backbone, as offline).

* **Training samples/s (update)**: batch size x steps / time of the policy updates (forward, backward,
  gradient clipping, optimizer step) on batches loaded and pre-processed beforehand, so that the number
  compares the policies and not the video decoder. **(with data)** adds the measured time to load and
  pre-process each batch (``num_workers=0``), which is what ``lerobot-train``'s ``smp/s`` shows.
* **Latency**: ``predict_action_chunk`` (one network call) and ``select_action`` (p50/p95 over a rollout
  of consecutive dataset frames, batch 1, after ``reset()``), on pre-processed observations, with
  temporal ensembling (``baku_sbr``'s default: a network call every step) and with plain chunk execution
  (10 actions per call; most calls pop a queue).

Targets (issue 5): ``baku_sbr`` trains at >= 1.5x ACT's samples/s, and its ``select_action`` p50 is at most
15 ms on the CPU. Run from the repository root::

    HF_HUB_OFFLINE=1 OMP_NUM_THREADS=1 .venv/bin/python benchmarks/policy_speed.py --threads 1
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import os
import platform
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

os.environ.setdefault("SVT_LOG", "1")  # quiet video encoder

import numpy as np  # noqa: E402
import torch  # noqa: E402

CAMERA = "observation.images.top"
STATE = "observation.state"
ACTION = "action"
IMAGE_SIZE = 96
DIM = 6
CHUNK = 10
REPO_ID = "bench/policy_speed"


@dataclass
class TrainResult:
    """Training-speed measurements of one policy."""

    name: str
    params: int
    update_sps: float
    with_data_sps: float


@dataclass
class LatencyResult:
    """Inference latency of one policy in one execution mode (milliseconds)."""

    name: str
    mode: str
    chunk_p50: float
    select_p50: float
    select_p95: float


def write_dataset(root: Path, episodes: int, length: int) -> Path:
    """Writes the benchmark dataset: a moving square seen by one 96x96 video camera, 6-d state/action."""
    from lerobot.datasets import LeRobotDataset

    features = {
        CAMERA: {
            "dtype": "video",
            "shape": (IMAGE_SIZE, IMAGE_SIZE, 3),
            "names": ["height", "width", "channels"],
        },
        STATE: {"dtype": "float32", "shape": (DIM,), "names": None},
        ACTION: {"dtype": "float32", "shape": (DIM,), "names": None},
        "sbr.weight": {"dtype": "float32", "shape": (1,), "names": None},
    }
    rng = np.random.default_rng(0)
    ds = LeRobotDataset.create(REPO_ID, fps=10, features=features, root=root, use_videos=True)
    for e in range(episodes):
        state = np.cumsum(rng.normal(0, 0.05, (length, DIM)), axis=0).astype(np.float32)
        for t in range(length):
            image = rng.integers(0, 40, (IMAGE_SIZE, IMAGE_SIZE, 3), dtype=np.uint8)
            y, x = (2 * t + 7 * e) % (IMAGE_SIZE - 12), (3 * t) % (IMAGE_SIZE - 12)
            image[y : y + 12, x : x + 12] = (250, 180, 30)
            ds.add_frame(
                {
                    CAMERA: image,
                    STATE: state[t],
                    ACTION: np.tanh(state[t] + 0.1),
                    "sbr.weight": np.array([1.0 if e % 2 == 0 else 0.81], np.float32),
                    "task": "reach",
                }
            )
        ds.save_episode()
    ds.finalize()
    return root


def policy_config(name: str, device: str, **overrides):
    """The benchmarked configuration of ``act`` or ``baku_sbr`` (chunks of 10 for both)."""
    from lerobot.policies.factory import make_policy_config

    name = name.split(" ")[0]
    if name == "act":
        kwargs = {"chunk_size": CHUNK, "n_action_steps": CHUNK, "pretrained_backbone_weights": None}
    else:
        kwargs = {"chunk_size": CHUNK}
    return make_policy_config(name, device=device, push_to_hub=False, **{**kwargs, **overrides})


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


def prepare(batch: dict, preprocessor, camera_keys: list[str]) -> dict:
    """What ``lerobot-train`` does to a loader batch: uint8 frames to floats, then the pre-processor."""
    for key in camera_keys:
        if key in batch and batch[key].dtype == torch.uint8:
            batch[key] = batch[key].float() / 255.0
    return preprocessor(batch)


def parse_overrides(text: str) -> dict:
    """``key=value;key=value`` (values as JSON where they parse, strings otherwise) to a dict."""
    overrides = {}
    for item in filter(None, text.split(";")):
        key, _, value = item.partition("=")
        try:
            overrides[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            overrides[key.strip()] = value
    return overrides


def bench_training(
    name: str, root: Path, args: argparse.Namespace, overrides: dict | None = None
) -> tuple[TrainResult, object, object]:
    """Training throughput of one policy; returns the result, the trained policy and its pre-processor."""
    from lerobot.datasets import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    config = policy_config(name, args.device, **(overrides or {}))
    meta = LeRobotDatasetMetadata(REPO_ID, root=root)
    dataset = LeRobotDataset(REPO_ID, root=root, delta_timestamps=resolve_delta_timestamps(config, meta))
    policy = make_policy(config, ds_meta=dataset.meta)
    preprocessor, _ = make_pre_post_processors(config, dataset_stats=dataset.meta.stats)
    loader = torch.utils.data.DataLoader(
        dataset,
        batch_size=args.batch_size,
        shuffle=True,
        num_workers=0,
        drop_last=True,
        generator=torch.Generator().manual_seed(0),
    )
    iterator = iter(loader)
    batches, data_time = [], 0.0
    for _ in range(args.warmup + args.train_steps):
        start = time.perf_counter()
        try:
            batch = next(iterator)
        except StopIteration:
            iterator = iter(loader)
            batch = next(iterator)
        batches.append(prepare(batch, preprocessor, dataset.meta.camera_keys))
        data_time += time.perf_counter() - start
    optim_config = config.get_optimizer_preset()
    optimizer = optim_config.build(policy.get_optim_params())
    policy.train()

    def update(batch: dict) -> None:
        loss, _ = policy.forward(batch)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), optim_config.grad_clip_norm)
        optimizer.step()
        optimizer.zero_grad()

    for batch in batches[: args.warmup]:
        update(batch)
    sync(args.device)
    start = time.perf_counter()
    for batch in batches[args.warmup :]:
        update(batch)
    sync(args.device)
    update_time = time.perf_counter() - start
    samples = args.batch_size * args.train_steps
    data_per_step = data_time / len(batches)
    result = TrainResult(
        name=name,
        params=sum(p.numel() for p in policy.parameters()),
        update_sps=samples / update_time,
        with_data_sps=samples / (update_time + data_per_step * args.train_steps),
    )
    logging.info("%s: %.1f samples/s (update), %.1f with data", name, result.update_sps, result.with_data_sps)
    return result, policy, preprocessor


def sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def rollout_observations(root: Path, preprocessor, n: int) -> list[dict]:
    """``n`` consecutive pre-processed single-frame observations (camera and state) of the dataset."""
    from lerobot.datasets import LeRobotDataset

    dataset = LeRobotDataset(REPO_ID, root=root)
    observations = []
    for i in range(n):
        frame = dataset[i % len(dataset)]
        observations.append(preprocessor({CAMERA: frame[CAMERA], STATE: frame[STATE]}))
    return observations


def bench_latency(name: str, mode: str, policy, observations: list[dict], args) -> LatencyResult:
    """p50 of ``predict_action_chunk`` and p50/p95 of ``select_action`` over a rollout."""
    policy.eval()
    chunk_times = []
    with torch.no_grad():
        for i, obs in enumerate(observations[: args.latency_steps // 2]):
            start = time.perf_counter()
            policy.predict_action_chunk(obs)
            sync(args.device)
            if i >= args.warmup:
                chunk_times.append(time.perf_counter() - start)
    select_times = []
    policy.reset()
    for i, obs in enumerate(observations):
        start = time.perf_counter()
        policy.select_action(obs)
        sync(args.device)
        if i >= args.warmup:
            select_times.append(time.perf_counter() - start)
    return LatencyResult(
        name,
        mode,
        chunk_p50=1e3 * percentile(chunk_times, 50),
        select_p50=1e3 * percentile(select_times, 50),
        select_p95=1e3 * percentile(select_times, 95),
    )


def with_execution(policy, mode: str):
    """A copy of a trained policy with temporal ensembling (``ensemble``) or chunk execution (``chunk``)."""
    from lerobot.policies.factory import get_policy_class

    config = copy.deepcopy(policy.config)
    if mode == "ensemble":
        config.temporal_ensemble_coeff, config.n_action_steps = 0.01, 1
    else:
        config.temporal_ensemble_coeff, config.n_action_steps = None, CHUNK
    clone = get_policy_class(config.type)(config)
    clone.load_state_dict(policy.state_dict())
    return clone.to(policy.config.device)


def markdown(train: list[TrainResult], latency: list[LatencyResult], args, load: str) -> str:
    act = next(r for r in train if r.name == "act")
    lines = [
        f"### Policy speed: {args.device}, torch threads {torch.get_num_threads()}, batch {args.batch_size}, "
        f"1 camera {IMAGE_SIZE}x{IMAGE_SIZE} + proprio ({DIM}), chunk {CHUNK}",
        "",
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} logical CPUs, load average {load}; "
        f"torch {torch.__version__}; {args.train_steps} timed training steps after {args.warmup} warm-up.",
        "",
        "| policy | parameters | train samples/s (update) | vs ACT | train samples/s (with data) |",
        "|---|---:|---:|---:|---:|",
    ]
    for r in train:
        ratio = r.update_sps / act.update_sps
        lines.append(
            f"| {r.name} | {r.params / 1e6:.2f} M | {r.update_sps:.1f} | {ratio:.2f}x "
            f"| {r.with_data_sps:.1f} |"
        )
    lines += [
        "",
        "| policy | execution | predict_action_chunk p50 (ms) | select_action p50 (ms) "
        "| select_action p95 (ms) |",
        "|---|---|---:|---:|---:|",
    ]
    for r in latency:
        lines.append(f"| {r.name} | {r.mode} | {r.chunk_p50:.2f} | {r.select_p50:.2f} | {r.select_p95:.2f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--threads", type=int, default=1, help="torch.set_num_threads (default 1).")
    parser.add_argument("--device", default="cpu", help="cpu or cuda.")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--train-steps", type=int, default=8, help="Timed training steps per policy.")
    parser.add_argument("--warmup", type=int, default=2, help="Untimed steps / calls first.")
    parser.add_argument("--latency-steps", type=int, default=100, help="select_action calls per mode.")
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--episode-length", type=int, default=40)
    parser.add_argument("--dataset-root", type=Path, help="Reuse (or create) the benchmark dataset here.")
    parser.add_argument(
        "--baku-variant",
        action="append",
        default=[],
        metavar="KEY=VALUE;...",
        help="Also benchmark baku_sbr with these config overrides, e.g. 'n_layers=4;resize_images=[64,64]' "
        "(repeatable).",
    )
    args = parser.parse_args(argv)

    logging.basicConfig(level=logging.INFO, format="%(message)s")
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    import lerobot_policy_sbr  # noqa: F401  (registers baku_sbr, as lerobot-train's plugin discovery does)

    with tempfile.TemporaryDirectory() as tmp:
        root = args.dataset_root or Path(tmp) / "dataset"
        if not (root / "meta" / "info.json").exists():
            logging.info("Writing the benchmark dataset to %s", root)
            write_dataset(root, args.episodes, args.episode_length)
        train, latency = [], []
        runs = [("act", {}), ("baku_sbr", {})]
        runs += [(f"baku_sbr ({v.replace(';', ', ')})", parse_overrides(v)) for v in args.baku_variant]
        for name, overrides in runs:
            result, policy, preprocessor = bench_training(name, root, args, overrides)
            train.append(result)
            observations = rollout_observations(root, preprocessor, args.latency_steps + args.warmup)
            for mode in ("ensemble", "chunk"):
                label = "temporal ensembling" if mode == "ensemble" else f"chunk execution ({CHUNK} per call)"
                latency.append(bench_latency(name, label, with_execution(policy, mode), observations, args))
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    print(markdown(train, latency, args, load))


if __name__ == "__main__":
    main()
