"""The `lerobot-sbr retrieve` command: its flags, its --config file, and the call into the pipeline."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from lerobot_sbr.datasets.camera_features import IMAGE_FEATURES, ImageFeatureOptions
from lerobot_sbr.engine.search import SEARCH_MODES
from lerobot_sbr.engine.world_model_training import ENCODER_MODES, WorldModelConfig
from lerobot_sbr.errors import SBRError


def add_retrieve_parser(sub) -> None:
    p = sub.add_parser(
        "retrieve",
        help="Retrieve useful segments of imperfect episodes and write a new LeRobotDataset.",
        description="State-based behavior retrieval: train a world model on all episodes, search backward "
        "from the expert states through the imperfect episodes, and write the expert episodes plus the "
        "retrieved segments (with per-frame weights) as a new LeRobotDataset v3.",
    )
    p.add_argument(
        "--config",
        help="JSON file of defaults for these flags (keys like repo_id, delta, k); "
        "flags given on the command line win.",
    )
    src = p.add_argument_group("source dataset")
    src.add_argument("--repo-id", help="Source LeRobotDataset repo id, e.g. user/pour_tea (required).")
    src.add_argument("--root", help="Local folder of the source dataset (otherwise the hub / HF cache).")
    src.add_argument("--revision", help="Hub revision of the source dataset.")
    ex = p.add_argument_group("expert episodes (exactly one)")
    ex.add_argument("--expert-episodes", help="Expert episode indices, e.g. '0-19,25'.")
    ex.add_argument("--expert-task", help="Episodes with this task string are expert.")
    ex.add_argument("--expert-repo-id", help="A second dataset (same features and fps) holding the experts.")
    ex.add_argument("--expert-root", help="Local folder of --expert-repo-id.")
    ex.add_argument(
        "--expert-success-key",
        help="Per-frame boolean feature (e.g. next.success): episodes whose last frame is true are expert.",
    )
    se = p.add_argument_group("search")
    se.add_argument(
        "--method",
        choices=["sbr", "ilid"],
        default="sbr",
        help="sbr: backward state-based search (default); ilid: the ILID-style baseline (a state "
        "discriminator; transitions whose state K steps ahead is expert-like).",
    )
    se.add_argument(
        "--ilid-threshold",
        type=float,
        default=0.5,
        help="--method ilid: discriminator probability above which a state is expert-like.",
    )
    se.add_argument(
        "--delta",
        type=float,
        nargs="+",
        default=[0.95],
        help="Threshold δ in [0, 1) on F; several values only with --dry-run. Default 0.95.",
    )
    se.add_argument("--k", type=int, default=10, help="Search steps K >= 1. Default 10.")
    se.add_argument("--gamma", type=float, default=0.9, help="Weight decay γ in (0, 1]: step k weighs γ^k.")
    se.add_argument(
        "--search",
        choices=SEARCH_MODES,
        default="trace",
        help="'trace' extends segments without holes; 'literal' is paper eq. 4-8 as written.",
    )
    se.add_argument(
        "--context-before",
        type=int,
        default=0,
        help="Context frames (weight 0) before each segment: the policy's observation history - 1.",
    )
    se.add_argument(
        "--context-after",
        type=int,
        default=9,
        help="Context frames (weight 0) after each segment: the policy's action chunk - 1.",
    )
    im = p.add_argument_group("camera features")
    im.add_argument(
        "--image-features",
        choices=IMAGE_FEATURES,
        default=None,
        help="How camera frames enter the state: frozen R3M/ResNet-18 features, 'scratch' (a small "
        "conv encoder trained with the world model; works offline) or none. Default r3m18 when the "
        "dataset has cameras.",
    )
    im.add_argument("--cameras", nargs="+", help="Camera keys to use (default: all observation.images.*).")
    im.add_argument(
        "--r3m-weights", help="R3M weights: a local file (hub or original layout) or a hub repo id."
    )
    im.add_argument("--resnet-weights", help="ImageNet ResNet-18 state dict (default: torchvision's cache).")
    im.add_argument("--scratch-size", type=int, default=32, help="Frame side for --image-features scratch.")
    im.add_argument("--cache-dir", help="Feature cache folder (default: under the LeRobot cache).")
    wm = p.add_argument_group("state encoder")
    defaults = WorldModelConfig()
    wm.add_argument(
        "--encoder",
        choices=ENCODER_MODES,
        default="world_model",
        help="world_model (eq. 3), autoencoder (reconstruction only) or none (raw states).",
    )
    wm.add_argument("--latent-dim", type=int, default=defaults.latent_dim)
    wm.add_argument("--hidden-dim", type=int, default=defaults.hidden_dim)
    wm.add_argument("--horizon", type=int, default=defaults.horizon, help="Latent rollout steps H.")
    wm.add_argument("--lam", type=float, default=defaults.lam, help="Loss decay λ in (0, 1].")
    wm.add_argument("--wm-steps", type=int, default=defaults.steps, help="World-model gradient steps.")
    wm.add_argument("--wm-batch-size", type=int, default=defaults.batch_size)
    wm.add_argument("--wm-lr", type=float, default=defaults.lr)
    wm.add_argument("--seed", type=int, default=defaults.seed)
    wm.add_argument("--device", default="cpu", help="Torch device (cpu, cuda, cuda:1, auto).")
    out = p.add_argument_group("output")
    out.add_argument("--output-repo-id", help="Repo id of the new dataset. Default <repo-id>_sbr.")
    out.add_argument(
        "--output-root", help="Folder of the new dataset. Default <root>_sbr, or the LeRobot cache."
    )
    out.add_argument("--force", action="store_true", help="Replace an existing output folder.")
    out.add_argument(
        "--dry-run", action="store_true", help="Print what each --delta retrieves; write nothing."
    )
    out.add_argument("--push-to-hub", action="store_true", help="Upload the new dataset to the hub.")
    out.add_argument("--no-progress", action="store_true", help="Hide progress bars.")


def _resolve_device(device: str) -> str:
    if device != "auto":
        import torch

        if device.startswith("cuda") and not torch.cuda.is_available():
            raise SBRError(f"--device {device} asked for CUDA, but torch sees no GPU; use --device cpu.")
        return device
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


def apply_config(args: argparse.Namespace, parser: argparse.ArgumentParser, argv: list[str]) -> None:
    """Fills flags not given on the command line from the JSON file of ``--config``."""
    path = Path(args.config)
    try:
        values = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise SBRError(f"Cannot read --config {path}: {e}.") from e
    sub = parser._subparsers._group_actions[0].choices[args.command]  # noqa: SLF001
    known = {a.dest: a for a in sub._actions}  # noqa: SLF001
    given = {
        a.dest
        for a in sub._actions  # noqa: SLF001
        for opt in a.option_strings
        if any(x == opt or x.startswith(opt + "=") for x in argv)
    }
    for key, value in values.items():
        if key not in known or key in ("config", "help"):
            raise SBRError(f"--config {path}: unknown key {key!r}; keys are flag names with '_' for '-'.")
        if key not in given:
            setattr(args, key, value)


def retrieve_command(args: argparse.Namespace) -> int:
    from lerobot_sbr.retrieve.pipeline import RetrieveOptions, run_retrieve, summary_lines

    if not args.repo_id:
        raise SBRError("--repo-id is required (on the command line or in --config).")
    if isinstance(args.delta, int | float):
        args.delta = [float(args.delta)]

    device = _resolve_device(args.device)
    opts = RetrieveOptions(
        repo_id=args.repo_id,
        root=args.root,
        revision=args.revision,
        expert_episodes=args.expert_episodes,
        expert_task=args.expert_task,
        expert_repo_id=args.expert_repo_id,
        expert_root=args.expert_root,
        expert_success_key=args.expert_success_key,
        deltas=args.delta,
        k=args.k,
        gamma=args.gamma,
        search=args.search,
        method=args.method,
        ilid_threshold=args.ilid_threshold,
        encoder=args.encoder,
        world_model=WorldModelConfig(
            latent_dim=args.latent_dim,
            hidden_dim=args.hidden_dim,
            horizon=args.horizon,
            lam=args.lam,
            steps=args.wm_steps,
            batch_size=args.wm_batch_size,
            lr=args.wm_lr,
            seed=args.seed,
        ),
        context_before=args.context_before,
        context_after=args.context_after,
        image=ImageFeatureOptions(
            kind=args.image_features,
            cameras=args.cameras,
            r3m_weights=args.r3m_weights,
            resnet_weights=args.resnet_weights,
            scratch_size=args.scratch_size,
            cache_dir=args.cache_dir,
            device=device,
            progress=not args.no_progress,
        ),
        device=device,
        output_repo_id=args.output_repo_id,
        output_root=args.output_root,
        force=args.force,
        dry_run=args.dry_run,
        push_to_hub=args.push_to_hub,
        progress=not args.no_progress,
    )
    outcome = run_retrieve(opts)
    print("\n".join(summary_lines(outcome)))
    return 0
