"""What ``act_sbr`` trains on (issue 29, item 4): the share of its training chunks' action steps that are
real frames rather than padding (``action_is_pad``), with the context of ``baku_sbr``'s chunk (9 frames
after each segment, the old default) and with that of ``act_sbr``'s own (99, ``--output.policy=act_sbr``).

For each dataset, one ``lerobot-sbr retrieve`` per context on the same inputs (the second run reuses the
cached world model, so both retrieve the same frames), then the output is opened as ``lerobot-train`` opens
it: ``LeRobotDataset`` with the ``delta_timestamps`` that LeRobot's ``resolve_delta_timestamps`` makes from
the ``act_sbr`` config (chunk 100), and every frame that trains (``sbr.weight`` > 0) is read through
``__getitem__``. Per frame, the share of its 100 action steps that are not ``action_is_pad``; the table gives
the mean over the retrieved frames, over the expert frames, and over all of them weighted by ``sbr.weight``
(``act_sbr``'s loss weights frames so, and averages each over its unpadded steps).

Datasets: toy-reach (generated, states only) and, with ``--g1``, the G1 teleoperation slice of
``tests/fixtures/g1_slice`` (real data; its camera removed with LeRobot's ``dataset_tools.remove_feature``
so that reading frames decodes no video: the search then runs on joint states, and the padding does not
depend on the camera).

Run: ``python benchmarks/act_chunk_padding.py [--g1] [--wm-steps 500] [--out
benchmarks/results/act_chunk_padding.md]``
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

if __package__ in (None, ""):  # run as a script: the repository root holds the `benchmarks` package
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import cpu_name, markdown_row, markdown_rule, set_env_defaults  # noqa: E402

set_env_defaults()

G1_FIXTURE = Path(__file__).resolve().parent.parent / "tests" / "fixtures" / "g1_slice"
G1_CAMERA = "observation.images.cam_high"
# (name in the table, retrieve flags): the old default context and the one --output.policy=act_sbr sets.
CONTEXTS = (
    ("baku_sbr context (9 after, old default)", ["--output.policy=baku_sbr"]),
    ("act_sbr context (99 after)", ["--output.policy=act_sbr"]),
)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The benchmark's flags."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--episodes", type=int, default=50, help="Toy-reach episodes of 60 frames.")
    parser.add_argument("--g1", action="store_true", help="Also the G1 slice of tests/fixtures.")
    parser.add_argument("--delta", default="0.9", help="δ of every run.")
    parser.add_argument("--wm-steps", type=int, default=500, help="World-model steps of every run.")
    parser.add_argument("--out", help="Markdown file for the table (a .json beside it holds the numbers).")
    return parser.parse_args(argv)


def toy_dataset(work: Path, episodes: int) -> tuple[str, Path, str]:
    """Toy-reach without a camera: 10 experts, then imperfect episodes."""
    from lerobot_sbr.sim.toy_reach import ToyReachConfig, write_toy_reach_dataset

    config = ToyReachConfig(n_expert=10, n_imperfect=episodes - 10)
    return "lerobot_sbr/toy_reach", write_toy_reach_dataset(work / "toy", config), "0-9"


def g1_dataset(work: Path) -> tuple[str, Path, str]:
    """The G1 slice without its camera (LeRobot's ``remove_feature``); episodes 0-1 are the experts."""
    from lerobot.datasets import LeRobotDataset
    from lerobot.datasets.dataset_tools import remove_feature

    copy = work / "g1_slice"
    shutil.copytree(G1_FIXTURE, copy, ignore=shutil.ignore_patterns("*.md", "LICENSE", "*.py"))
    source = LeRobotDataset("local/g1_slice", root=copy)
    remove_feature(source, G1_CAMERA, output_dir=work / "g1_states", repo_id="local/g1_states")
    return "local/g1_states", work / "g1_states", "0-1"


def retrieve(repo_id: str, root: Path, experts: str, out: Path, flags: list[str], args, cache: Path) -> dict:
    """One ``lerobot-sbr retrieve`` in this process; returns its report."""
    from lerobot_sbr.retrieve.command import config_from_args
    from lerobot_sbr.retrieve.pipeline import run_retrieve

    argv = ["--repo-id", repo_id, "--root", root, "--expert-episodes", experts, "--delta", args.delta]
    argv += ["--wm-steps", args.wm_steps, "--cache-dir", cache, "--output-root", out, "--no-progress", *flags]
    outcome = run_retrieve(config_from_args([str(a) for a in argv]))
    return dict(outcome.report.to_dict() if hasattr(outcome.report, "to_dict") else outcome.report)


def chunk_shares(repo_id: str, root: Path) -> dict:
    """The shares of real action steps in ``act_sbr``'s chunks over the frames of the output at ``root``
    that train (weight > 0), read through ``LeRobotDataset`` with the ``act_sbr`` config's
    ``delta_timestamps``."""
    import numpy as np
    from lerobot.datasets import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.datasets.factory import resolve_delta_timestamps

    from lerobot_sbr.constants import STEP_KEY, WEIGHT_KEY
    from lerobot_sbr.policies.act_sbr.configuration_act_sbr import ActSbrConfig

    config = ActSbrConfig(device="cpu")
    delta = resolve_delta_timestamps(config, LeRobotDatasetMetadata(repo_id, root=root))
    dataset = LeRobotDataset(repo_id, root=root, delta_timestamps=delta)
    columns = dataset.hf_dataset.with_format("numpy", columns=[WEIGHT_KEY, STEP_KEY])[:]
    weights = np.asarray(columns[WEIGHT_KEY], dtype=np.float64).reshape(-1)
    steps = np.asarray(columns[STEP_KEY]).reshape(-1)
    trains = np.flatnonzero(weights > 0)
    real = np.array([1.0 - dataset[int(i)]["action_is_pad"].float().mean().item() for i in trains])
    retrieved, expert = steps[trains] >= 0, steps[trains] == -1
    return {
        "chunk": config.chunk_size,
        "frames": len(weights),
        "context_frames": int((steps == -2).sum()),
        "retrieved_frames": int(retrieved.sum()),
        "expert_frames": int(expert.sum()),
        "real_share_retrieved": float(real[retrieved].mean()) if retrieved.any() else None,
        "real_share_expert": float(real[expert].mean()) if expert.any() else None,
        "real_share_weighted": float(np.average(real, weights=weights[trains])),
    }


def _share(value: float | None) -> str:
    return "–" if value is None else f"{value:.1%}"


def table(results: list[dict]) -> list[str]:
    """The markdown table: one row per dataset and context."""
    header = ["dataset", "context", "output frames", "context frames", "retrieved frames"]
    header += ["real steps, retrieved", "real steps, expert", "real steps, weighted by sbr.weight"]
    rows = [markdown_row(header), markdown_rule(len(header))]
    for r in results:
        cells = [r["dataset"], r["context"], str(r["frames"]), str(r["context_frames"])]
        cells += [str(r["retrieved_frames"]), _share(r["real_share_retrieved"])]
        cells += [_share(r["real_share_expert"]), _share(r["real_share_weighted"])]
        rows.append(markdown_row(cells))
    return rows


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="act_chunk_padding_"))
    started = time.perf_counter()
    try:
        datasets = [("toy-reach, states", *toy_dataset(work, args.episodes))]
        if args.g1:
            datasets.append(("G1 slice, joint states", *g1_dataset(work)))
        results = []
        for name, repo_id, root, experts in datasets:
            cache = work / f"cache_{len(results)}"
            for context, flags in CONTEXTS:
                out = work / f"out_{len(results)}"
                report = retrieve(repo_id, root, experts, out, flags, args, cache)
                p = report["parameters"]
                shares = chunk_shares(f"{repo_id}_sbr", out)
                results.append({"dataset": name, "context": context, **shares})
                results[-1] |= {"context_before": p["context_before"], "context_after": p["context_after"]}
                print(json.dumps(results[-1]), flush=True)
        lines = [
            "# What act_sbr trains on: real action steps vs padding (issue 29, item 4)",
            "",
            f"`act_sbr` with its defaults (chunk {results[0]['chunk']}) reads each frame's next "
            f"{results[0]['chunk']} actions; steps past the end of an output episode are padding "
            "(`action_is_pad`) and carry no loss. Shares over the frames that train (`sbr.weight` > 0), read "
            "through `LeRobotDataset` with `resolve_delta_timestamps(ActSbrConfig())`. Both contexts of a "
            f"dataset retrieve the same frames (δ {args.delta}, {args.wm_steps} world-model steps, one world "
            f"model). CPU {cpu_name()}; {time.perf_counter() - started:.0f} s in all.",
            "",
            "Command: `python benchmarks/act_chunk_padding.py "
            + " ".join(argv if argv is not None else sys.argv[1:])
            + "`",
            "",
            *table(results),
        ]
        print("\n".join(lines))
        if args.out:
            Path(args.out).write_text("\n".join(lines) + "\n")
            Path(args.out).with_suffix(".json").write_text(json.dumps(results, indent=2) + "\n")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
