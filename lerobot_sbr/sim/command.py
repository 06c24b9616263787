"""The `lerobot-sbr make-dataset` command: toy-reach or MetaWorld mixed-quality datasets."""

from __future__ import annotations

import argparse

from lerobot_sbr.errors import SBRError


def add_make_dataset_parser(sub) -> None:
    p = sub.add_parser("make-dataset", help="Generate a mixed-quality LeRobotDataset (the embedded default).")
    p.add_argument(
        "kind",
        choices=["toy-reach", "metaworld"],
        help="toy-reach: a 2-D point arm reaching a goal (no mujoco); metaworld: a MetaWorld task with its "
        "scripted expert and imperfect episodes (needs the [sim] extra).",
    )
    p.add_argument("--out", required=True, help="Folder to write the dataset to.")
    p.add_argument("--repo-id", help="Default lerobot_sbr/toy_reach, or lerobot_sbr/metaworld_<task>.")
    p.add_argument("--n-expert", type=int, help="Expert episodes (default: toy-reach 10, metaworld 20).")
    p.add_argument(
        "--n-imperfect", type=int, help="Imperfect episodes (default: toy-reach 40, metaworld 100)."
    )
    p.add_argument(
        "--image-size",
        type=int,
        help="Side of the rendered cameras, 0 for none (default: toy-reach 0, metaworld 64, at least 32).",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--force", action="store_true", help="Replace an existing folder.")
    mw = p.add_argument_group("metaworld only")
    mw.add_argument("--task", help="MetaWorld v3 task (default pick-place-v3).")
    mw.add_argument("--cameras", nargs="+", help="MetaWorld cameras to record (default: corner2 gripperPOV).")
    mw.add_argument(
        "--mix",
        nargs="+",
        help="Imperfect kinds, cycled in order (repeat one to weight it); default all of noisy_0.3 noisy_0.6 "
        "noisy_1.0 wrong_goal failed_grasp random recovery (noisy_<σ> takes any σ > 0).",
    )
    mw.add_argument("--episode-length", type=int, help="Most frames per episode at 80 fps (default 200).")


def make_dataset_command(args: argparse.Namespace) -> int:
    if args.kind == "metaworld":
        from lerobot_sbr.sim.metaworld_data import run_make_dataset

        return run_make_dataset(args)
    given = [f for f in ("task", "cameras", "mix", "episode_length") if getattr(args, f) is not None]
    if given:
        flags = ", ".join("--" + f.replace("_", "-") for f in given)
        raise SBRError(f"{flags}: metaworld flags; toy-reach does not take them.")
    from lerobot_sbr.sim.toy_reach import ToyReachConfig, write_toy_reach_dataset

    repo_id = args.repo_id or "lerobot_sbr/toy_reach"
    config = ToyReachConfig(
        n_expert=10 if args.n_expert is None else args.n_expert,
        n_imperfect=40 if args.n_imperfect is None else args.n_imperfect,
        image_size=args.image_size or 0,
        seed=args.seed,
    )
    root = write_toy_reach_dataset(args.out, config, repo_id=repo_id, force=args.force)
    print(f"Wrote {repo_id} to {root}: {config.n_expert} expert + {config.n_imperfect} imperfect episodes.")
    return 0
