"""What SBR retrieves on a real teleoperation dataset, and why (issue 29, item 8).

On the public Unitree G1 dataset (``YifanTian07/G1-policy-train``: 100 demonstrations of one task, 26-d joint
state/action) experts 1-10 retrieve frames from a handful of the other demonstrations only. This script
measures the candidate causes on the joint states (the camera is not needed for any of them):

1. **Recording order**: does each episode's distance to the experts follow its index (recording order)?
2. **Normalisation of F by d_max**: what F and the retrieval look like with d_max set to the 99th percentile.
3. **The encoder**: standardised raw states (``none``) against world-model latents (``world_model``).
4. **The experts' own spread**: each expert episode's distance to the *other* experts against the δ radius,
   i.e. whether a held-out expert demonstration would itself count as reached.
5. **Per-demonstration offsets**: the share of the state variance that lies between episodes.
6. The radius set to the experts' own spread (what the removed ``expert_spread`` criterion did).

It reads the dataset's parquet files from ``--source`` (a LeRobot v2.1 or v3.0 folder, unchanged: nothing is
written there), standardises the states and actions as ``lerobot-sbr retrieve`` does
(:class:`~lerobot_sbr.engine.standardize.BlockStandardizer`,
:func:`~lerobot_sbr.engine.standardize.standardize_actions`), trains the world model with the default
:class:`~lerobot_sbr.engine.world_model_training.WorldModelConfig` and runs the default backward search
(:class:`~lerobot_sbr.engine.search.SearchConfig`: δ 0.95, K 10, trace) through the engine, arrays in and
arrays out. The world model is trained once; each ``--experts`` selection gets its own table (one column per
embedding: raw states, raw arm joints only, world-model latents). It prints the markdown tables.

Run: ``python benchmarks/real_dataset_retrieval.py --source DIR [--mirror GIT_DIR]
[--experts 1-10 [--experts 5,15,...]] [--exclude ...] [--threads 1] [--out FILE.md]``
(``FILE.json`` beside it gets the numbers).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

if __package__ in (None, ""):  # run as a script: the repository root holds the `benchmarks` package
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import cpu_name, markdown_row, markdown_rule, set_env_defaults  # noqa: E402
from benchmarks.real_dataset import write_snapshot  # noqa: E402

set_env_defaults()

import numpy as np  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402
import torch  # noqa: E402

from lerobot_sbr.engine.search import SearchConfig, backward_search, nearest_distances  # noqa: E402
from lerobot_sbr.engine.standardize import BlockStandardizer, standardize_actions  # noqa: E402
from lerobot_sbr.engine.world_model_training import WorldModelConfig, embed  # noqa: E402
from lerobot_sbr.episode_ranges import expand_ranges, parse_ranges  # noqa: E402

logger = logging.getLogger(__name__)

DELTA = 0.95
LOW_F = 0.60
ARM_DIMS = 14  # the G1's 7 + 7 arm joints; the 12 Inspire hand joints follow


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The script's flags."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", type=Path, required=True, help="LeRobot v2.1 or v3.0 dataset folder.")
    parser.add_argument(
        "--experts",
        action="append",
        help="Expert episode indices, e.g. 1-10; repeat the flag for several selections (default 1-10).",
    )
    parser.add_argument(
        "--exclude", default="", help="Episodes to leave out, e.g. the ones whose video is missing."
    )
    parser.add_argument(
        "--mirror",
        type=Path,
        default=None,
        help="A git directory of the dataset repository (e.g. a bare mirror): its files at HEAD are written "
        "to --source first when --source does not exist (benchmarks/real_dataset.py's write_snapshot; the "
        "videos the repository lacks are left out).",
    )
    parser.add_argument(
        "--camera",
        action="store_true",
        help="Also compare the first camera frames (v2.1 videos under --source) by recording order.",
    )
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1).")
    parser.add_argument("--seed", type=int, default=0, help="World-model seed.")
    parser.add_argument("--out", type=Path, default=None, help="Also write the markdown report here.")
    return parser.parse_args(argv)


def expand(spec: str) -> list[int]:
    """``"1-3,7"`` -> ``[1, 2, 3, 7]``."""
    return expand_ranges(parse_ranges(spec, "--experts/--exclude")) if spec else []


def load_frames(source: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """States, actions and episode index of every frame, episodes contiguous and in time order.

    Args:
        source: A LeRobot v2.1 (``data/chunk-*/episode_*.parquet``) or v3.0 (``data/chunk-*/file-*.parquet``)
            dataset folder.
    """
    files = sorted((source / "data").glob("chunk-*/*.parquet"))
    if not files:
        raise FileNotFoundError(f"No parquet files under {source / 'data'}.")
    columns = ["episode_index", "frame_index", "observation.state", "action"]
    tables = [pq.read_table(f, columns=columns).to_pandas() for f in files]
    import pandas as pd

    df = pd.concat(tables, ignore_index=True).sort_values(["episode_index", "frame_index"], kind="stable")
    states = np.stack(df["observation.state"].to_numpy()).astype(np.float64)
    actions = np.stack(df["action"].to_numpy()).astype(np.float64)
    return states, actions, df["episode_index"].to_numpy()


def spearman(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman rank correlation (no ties expected)."""
    rx = np.argsort(np.argsort(x)).astype(float)
    ry = np.argsort(np.argsort(y)).astype(float)
    return float(np.corrcoef(rx, ry)[0, 1])


def nearest(queries: np.ndarray, references: np.ndarray) -> np.ndarray:
    """Each query's distance to its nearest reference (float64, centred as the search does)."""
    q = torch.as_tensor(queries, dtype=torch.float64)
    r = torch.as_tensor(references, dtype=torch.float64)
    center = torch.cat([q, r]).mean(0)
    return nearest_distances(q - center, r - center).numpy()


def expert_spread(z_e: np.ndarray, ep_e: np.ndarray) -> dict[int, np.ndarray]:
    """Per expert episode, each of its frames' distance to the nearest frame of another expert episode."""
    return {int(e): nearest(z_e[ep_e == e], z_e[ep_e != e]) for e in np.unique(ep_e)}


def first_camera_frames(source: Path, episodes: np.ndarray, size: int = 32) -> dict[int, np.ndarray]:
    """The first camera frame of each episode with a v2.1 video, downsized to ``size`` x ``size``, in [0, 1].

    Args:
        source: A LeRobot v2.1 folder (``videos/chunk-*/observation.images.*/episode_*.mp4``).
        episodes: The episodes to read; those without a video are left out.
    """
    import av
    import cv2

    frames = {}
    for e in episodes:
        paths = sorted((source / "videos").glob(f"chunk-*/observation.images.*/episode_{int(e):06d}.mp4"))
        if not paths:
            continue
        with av.open(str(paths[0])) as container:
            rgb = next(container.decode(video=0)).to_ndarray(format="rgb24")
        frames[int(e)] = cv2.resize(rgb, (size, size), interpolation=cv2.INTER_AREA).astype(np.float64) / 255
    return frames


def camera_order(frames: dict[int, np.ndarray], experts: list[int]) -> dict:
    """Whether the first camera frames drift with recording order: distances between them (RMS per pixel)."""
    eps = np.array(sorted(frames))
    flat = {e: frames[e].ravel() for e in eps}

    def dist(a: int, b: int) -> float:
        return float(np.sqrt(np.mean((flat[a] - flat[b]) ** 2)))

    expert_eps = [e for e in eps if e in set(experts)]
    others = [e for e in eps if e not in set(experts)]
    to_experts = {e: min(dist(e, x) for x in expert_eps) for e in others}
    nxt = [dist(a, b) for a, b in zip(eps[:-1], eps[1:], strict=True)]
    far = [float(np.median([dist(e, f) for f in eps if abs(f - e) >= 20])) for e in eps]
    blocks = {
        f"{b}-{b + 9}": float(np.median([v for e, v in to_experts.items() if b <= e <= b + 9]))
        for b in range(0, int(eps.max()) + 1, 10)
        if any(b <= e <= b + 9 for e in to_experts)
    }
    return {
        "episodes_with_video": len(eps),
        "next_vs_far": (float(np.median(nxt)), float(np.median(far))),
        "spearman_index_vs_distance_to_experts": spearman(
            np.array(list(to_experts), float), np.array(list(to_experts.values()))
        ),
        "distance_to_experts_by_block": blocks,
    }


def measure(
    latents: np.ndarray, episode: np.ndarray, experts: list[int], states_for_dims: np.ndarray | None
) -> dict:
    """Every measurement of one embedding; see the module docstring."""
    is_e = np.isin(episode, experts)
    z_e, z_o, ep_e, ep_o = latents[is_e], latents[~is_e], episode[is_e], episode[~is_e]
    d = nearest(z_o, z_e)
    d_min, d_max, p99 = float(d.min()), float(d.max()), float(np.quantile(d, 0.99))
    radius = d_max - DELTA * (d_max - d_min)
    others = np.unique(ep_o)

    def retrieval(delta: float, k: int = 10) -> tuple[int, int, np.ndarray]:
        res = backward_search(z_e, z_o, ep_o, SearchConfig(delta=delta, k=k))
        eps = np.unique(ep_o[res.retrieved])
        return res.num_retrieved, len(eps), eps

    f0 = (d_max - d) / (d_max - d_min)
    max_f = np.array([f0[ep_o == e].max() for e in others])
    median_f = np.array([np.median(f0[ep_o == e]) for e in others])
    first = np.r_[True, ep_o[1:] != ep_o[:-1]]  # each other episode's first frame (its start posture)
    n, n_eps, eps = retrieval(DELTA)
    n_k100, n_eps_k100, _ = retrieval(DELTA, k=100)
    expert_like = d <= radius  # F_0 > δ: removed from the candidates, never retrieved themselves
    # Recording order in blocks of 10 episodes: median over the block's episodes of their median distance.
    blocks = {
        f"{b}-{b + 9}": float(np.median([np.median(d[ep_o == e]) for e in others if b <= e <= b + 9]))
        for b in range(0, int(others.max()) + 1, 10)
        if np.any((others >= b) & (others <= b + 9))
    }
    # Session structure: each episode's median distance to its successor in recording order vs. to
    # episodes at least 20 indices away (nearest-frame distances, episode to episode).
    all_eps = np.unique(episode)
    by_ep = {int(e): latents[episode == e] for e in all_eps}
    next_d, far_d = [], []
    rng = np.random.default_rng(0)
    for e in all_eps[:-1]:
        nxt = all_eps[all_eps > e][0]
        next_d.append(np.median(nearest(by_ep[int(e)], by_ep[int(nxt)])))
        far = all_eps[np.abs(all_eps - e) >= 20]
        far_d.append(
            np.median([np.median(nearest(by_ep[int(e)], by_ep[int(f)])) for f in rng.choice(far, 5)])
        )
    # F with d_max := the 99th percentile (F clipped to [0, 1]): the radius rule without the farthest frames.
    f99 = np.clip((p99 - d) / (p99 - d_min), 0, 1)
    max_f99 = np.array([f99[ep_o == e].max() for e in others])
    radius99 = p99 - DELTA * (p99 - d_min)
    delta99 = (d_max - radius99) / (d_max - d_min)  # the engine's δ with the same radius
    n99, n_eps99, _ = retrieval(delta99)
    # Recording order: each other episode's median nearest-expert distance against its index.
    med = np.array([np.median(d[ep_o == e]) for e in others])
    rho = spearman(others.astype(float), med)
    # The experts' own spread: a held-out expert frame counts as reached if within the radius.
    spread = expert_spread(z_e, ep_e)
    per_expert_median = np.array([np.median(v) for v in spread.values()])
    all_spread = np.concatenate(list(spread.values()))
    held_out_reached = float((all_spread <= radius).mean())
    held_out_f = (d_max - all_spread) / (d_max - d_min)
    # The radius set to the experts' own spread (what the removed expert_spread criterion of --delta auto
    # chose), as the δ that gives it.
    auto_delta = float(np.clip((d_max - np.median(all_spread)) / (d_max - d_min), 0.0, 0.999))
    n_auto, n_eps_auto, _ = retrieval(auto_delta)
    # Between-episode share of the variance (per-demonstration offsets), averaged over the dimensions.
    means = np.stack([latents[episode == e].mean(0) for e in np.unique(episode)])
    between = float((means.var(0) / np.maximum(latents.var(0), 1e-12)).mean())
    out = {
        "d_min": d_min,
        "d_max": d_max,
        "p99": p99,
        "radius": radius,
        "retrieved_frames": n,
        "retrieved_episodes": n_eps,
        "retrieved_episode_ids": eps.tolist(),
        "retrieved_frames_k100": n_k100,
        "retrieved_episodes_k100": n_eps_k100,
        "expert_like_frames": int(expert_like.sum()),
        "expert_like_episodes": len(np.unique(ep_o[expert_like])),
        "median_distance_by_block": blocks,
        "median_distance_to_next_episode": float(np.median(next_d)),
        "median_distance_to_far_episode": float(np.median(far_d)),
        "num_other_frames": len(z_o),
        "num_other_episodes": len(others),
        "episodes_max_f_le_0.6": int((max_f <= LOW_F).sum()),
        "median_of_max_f": float(np.median(max_f)),
        "episodes_median_f_le_0.6": int((median_f <= LOW_F).sum()),
        "first_frames_within_radius": int((d[first] <= radius).sum()),
        "first_frame_median_distance": float(np.median(d[first])),
        "p99_episodes_max_f_le_0.6": int((max_f99 <= LOW_F).sum()),
        "p99_radius": radius99,
        "p99_retrieved_frames": n99,
        "p99_retrieved_episodes": n_eps99,
        "spearman_index_vs_median_distance": rho,
        "median_distance_first_10_after": float(np.median(med[:10])),
        "median_distance_rest": float(np.median(med[10:])),
        "expert_median_to_other_experts_min": float(per_expert_median.min()),
        "expert_median_to_other_experts_median": float(np.median(per_expert_median)),
        "expert_median_to_other_experts_max": float(per_expert_median.max()),
        "held_out_expert_frames_within_radius": held_out_reached,
        "held_out_expert_median_f": float(np.median(held_out_f)),
        "imperfect_median_distance": float(np.median(d)),
        "auto_delta": auto_delta,
        "auto_radius": float(np.median(all_spread)),
        "auto_retrieved_frames": n_auto,
        "auto_retrieved_episodes": n_eps_auto,
        "between_episode_variance_share": between,
    }
    if states_for_dims is not None:
        # Which joints make the nearest-expert distance: squared difference per dimension, arm vs hand.
        xo, xe = states_for_dims[~is_e], states_for_dims[is_e]
        idx = np.empty(len(xo), dtype=int)
        xe_t = torch.as_tensor(xe)
        for i in range(0, len(xo), 4096):
            idx[i : i + 4096] = torch.cdist(torch.as_tensor(xo[i : i + 4096]), xe_t).argmin(1).numpy()
        sq = ((xo - xe[idx]) ** 2).sum(0)
        out["arm_share_of_squared_distance"] = float(sq[:ARM_DIMS].sum() / sq.sum())
    return out


ROWS = [
    ("frames / episodes retrieved (δ 0.95, K 10, trace)", "retrieved"),
    ("same, K 100", "k100"),
    ("frames / episodes within r of the experts (F_0 > δ: expert-like, never retrieved)", "expert_like"),
    ("other episodes with max F ≤ 0.60", "low_f"),
    ("median over other episodes of their max F", "median_of_max_f"),
    ("other episodes whose median F ≤ 0.60", "low_median_f"),
    (
        "other episodes whose first frame (start posture) is within r; median distance of first frames",
        "first",
    ),
    ("d_min / 99th pct / d_max of nearest-expert distance", "range"),
    ("radius r at δ 0.95", "radius"),
    ("median nearest-expert distance of an other frame", "imperfect_median_distance"),
    ("expert episode's median distance to the other experts (min / median / max)", "spread"),
    ("held-out expert frames within r (F of held-out expert frames, median)", "held_out"),
    ("Spearman ρ(episode index, median distance to experts)", "rho"),
    ("median distance: 10 episodes recorded right after / the rest", "order"),
    ("median distance to the experts by block of 10 episodes (recording order)", "blocks"),
    ("episode to the next one recorded / to 5 episodes >= 20 indices away (median distance)", "session"),
    ("d_max := 99th pct: radius, frames / episodes retrieved, episodes max F ≤ 0.60", "p99"),
    ("`--delta auto` (expert_spread): δ, r, frames / episodes retrieved", "auto"),
    ("between-episode share of the variance (mean over dims)", "between"),
    ("arm joints' share of the squared nearest-expert distance (14 of 26 dims, the rest: hands)", "arm"),
]


def cell(m: dict, key: str) -> str:
    """One table cell of measurement ``m``."""
    if key == "retrieved":
        return (
            f"{m['retrieved_frames']} of {m['num_other_frames']} / {m['retrieved_episodes']} of "
            f"{m['num_other_episodes']} (episodes {', '.join(map(str, m['retrieved_episode_ids']))})"
        )
    if key == "low_median_f":
        return f"{m['episodes_median_f_le_0.6']} of {m['num_other_episodes']}"
    if key == "first":
        return f"{m['first_frames_within_radius']}; {m['first_frame_median_distance']:.2f}"
    if key == "k100":
        return f"{m['retrieved_frames_k100']} / {m['retrieved_episodes_k100']}"
    if key == "expert_like":
        return f"{m['expert_like_frames']} / {m['expert_like_episodes']}"
    if key == "blocks":
        return ", ".join(f"{k}: {v:.2f}" for k, v in m["median_distance_by_block"].items())
    if key == "session":
        return f"{m['median_distance_to_next_episode']:.2f} / {m['median_distance_to_far_episode']:.2f}"
    if key == "low_f":
        return f"{m['episodes_max_f_le_0.6']} of {m['num_other_episodes']}"
    if key == "range":
        return f"{m['d_min']:.3f} / {m['p99']:.2f} / {m['d_max']:.2f}"
    if key == "spread":
        return (
            f"{m['expert_median_to_other_experts_min']:.2f} / "
            f"{m['expert_median_to_other_experts_median']:.2f} / "
            f"{m['expert_median_to_other_experts_max']:.2f}"
        )
    if key == "held_out":
        return (
            f"{100 * m['held_out_expert_frames_within_radius']:.1f} % (F {m['held_out_expert_median_f']:.2f})"
        )
    if key == "rho":
        return f"{m['spearman_index_vs_median_distance']:+.2f}"
    if key == "order":
        return f"{m['median_distance_first_10_after']:.2f} / {m['median_distance_rest']:.2f}"
    if key == "p99":
        return (
            f"{m['p99_radius']:.2f}, {m['p99_retrieved_frames']} / {m['p99_retrieved_episodes']}, "
            f"{m['p99_episodes_max_f_le_0.6']}"
        )
    if key == "auto":
        return (
            f"{m['auto_delta']:.3f}, {m['auto_radius']:.2f}, {m['auto_retrieved_frames']} / "
            f"{m['auto_retrieved_episodes']}"
        )
    if key == "between":
        return f"{100 * m['between_episode_variance_share']:.0f} %"
    if key == "arm":
        return (
            f"{100 * m['arm_share_of_squared_distance']:.0f} %"
            if "arm_share_of_squared_distance" in m
            else "-"
        )
    value = m[key]
    return f"{value:.3f}" if isinstance(value, float) else str(value)


def report(results: dict[str, dict], experts: str) -> str:
    """The markdown table of every measurement for one expert selection, one column per embedding."""
    names = {"none": "`--encoder none`", "none, arm joints only": "`none`, arm joints only"}
    lines = [
        f"### Experts `{experts}`",
        "",
        "| measurement | " + " | ".join(names.get(k, f"`--encoder {k}`") for k in results) + " |",
        markdown_rule(1 + len(results)),
    ]
    for label, key in ROWS:
        lines.append(markdown_row([label, *(cell(m, key) for m in results.values())]))
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    """Runs the measurements for each expert selection and embedding and prints the tables."""
    args = parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    torch.set_num_threads(args.threads)
    if args.mirror is not None and not args.source.exists():
        write_snapshot(args.mirror, args.source)
    states, actions, episode = load_frames(args.source)
    keep = ~np.isin(episode, expand(args.exclude))
    states, actions, episode = states[keep], actions[keep], episode[keep]
    std_states = BlockStandardizer.fit(states, [states.shape[1]], ["observation.state"]).transform(states)
    arm = states[:, :ARM_DIMS]
    embeddings = {
        "none": std_states,
        "none, arm joints only": BlockStandardizer.fit(arm, [ARM_DIMS], ["arm"]).transform(arm),
    }
    t0 = time.perf_counter()
    embeddings["world_model"], _, _ = embed(
        std_states,
        standardize_actions(actions),
        episode,
        "world_model",
        WorldModelConfig(seed=args.seed),
        progress=False,
    )
    world_model_s = time.perf_counter() - t0
    present = set(episode.tolist())
    sections, results = [], {}
    camera = first_camera_frames(args.source, np.unique(episode)) if args.camera else {}
    for spec in args.experts or ["1-10"]:
        experts = [e for e in expand(spec) if e in present]
        results[spec] = {
            name: measure(z, episode, experts, std_states if name == "none" else None)
            for name, z in embeddings.items()
        }
        sections.append(report(results[spec], spec))
        if camera:
            cam = camera_order(camera, experts)
            results[spec]["camera_first_frames"] = cam
            sections.append(
                f"First camera frames (32x32 RGB, RMS pixel distance, {cam['episodes_with_video']} episodes "
                f"with a video): to the next episode recorded {cam['next_vs_far'][0]:.3f}, to episodes >= 20 "
                f"away {cam['next_vs_far'][1]:.3f}; Spearman ρ(index, distance to the experts' first frames) "
                f"{cam['spearman_index_vs_distance_to_experts']:+.2f}; by block of 10: "
                + ", ".join(f"{k}: {v:.3f}" for k, v in cam["distance_to_experts_by_block"].items())
                + ".\n"
            )
    header = {
        "source": str(args.source),
        "frames": len(states),
        "episodes": len(present),
        "excluded": args.exclude,
        "threads": args.threads,
        "cpu": cpu_name(),
        "world_model_s": world_model_s,
    }
    meta = (
        f"Source: `{args.source}`; {header['frames']} frames, {header['episodes']} episodes; excluded "
        f"`{args.exclude or 'none'}`; joint states only (26-d); torch threads {args.threads}; CPU "
        f"{header['cpu']}; world model: default `WorldModelConfig` (seed {args.seed}), trained once in "
        f"{world_model_s:.0f} s; search: default `SearchConfig` (δ 0.95, K 10, γ 0.9, trace, exact)."
    )
    text = meta + "\n\n" + "\n".join(sections)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.with_suffix(".json").write_text(json.dumps({"header": header, "results": results}, indent=1))
        args.out.write_text(text)


if __name__ == "__main__":
    main()
