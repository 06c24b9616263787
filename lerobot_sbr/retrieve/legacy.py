"""The spellings `lerobot-sbr retrieve` had before its draccus config tree, kept so that existing command
lines (``--repo-id user/pour_tea --root DIR --expert-episodes 0-19``) and flat ``--config`` files run as
they are.

Each old flag is one :class:`~lerobot_sbr.command_config.spellings.Alias` (``--expert-episodes X`` is
``--expert.type=episodes --expert.episodes=X``); :data:`SPELLINGS` adds the flags with rules of their own
(``--delta``, ``--delta-criterion``, the weights flags). :mod:`lerobot_sbr.command_config.spellings` does
the rewriting.
"""

from __future__ import annotations

from typing import Any

from lerobot_sbr.command_config.spellings import Alias, Spellings
from lerobot_sbr.command_config.spellings import translate_argv as _translate_argv
from lerobot_sbr.command_config.spellings import translate_mapping as _translate_mapping
from lerobot_sbr.errors import SBRError

REMOVED = (
    "no measured case favoured it (benchmarks/results/README.md keeps the numbers); drop the flag, or use "
    "lerobot-sbr 0.x for the runs that used it"
)


def _expert(rule: str, key: str) -> Alias:
    return Alias(f"expert.{key}", sets={"expert.type": rule})


ALIASES: dict[str, Alias] = {
    "repo_id": Alias("dataset.repo_id"),
    "root": Alias("dataset.root"),
    "revision": Alias("dataset.revision"),
    "exclude_episodes": Alias("dataset.exclude_episodes"),
    "feature_map": Alias("dataset.feature_map", "list"),
    "camera_map": Alias("dataset.camera_map", "list"),
    "joint_map": Alias("dataset.joint_map", "list"),
    "expert_episodes": _expert("episodes", "episodes"),
    "expert_task": _expert("task", "task"),
    "expert_success_key": _expert("success_key", "key"),
    "expert_repo_id": _expert("dataset", "repo_id"),
    "expert_root": Alias("expert.root"),
    "prior_repo_id": Alias("priors.repo_ids", "list"),
    "prior_root": Alias("priors.roots", "list"),
    "prior_tasks": Alias("priors.tasks", "list"),
    "method": Alias("method.type"),
    "ilid_threshold": Alias("method.threshold"),
    "delta": Alias("search.delta", "list"),  # several values or 'auto': see _delta_keys
    "delta_criterion": Alias(None),  # 'holdout', the one criterion left; see _check_criterion
    "k": Alias("search.k"),
    "gamma": Alias("search.gamma"),
    "search": Alias("search.mode"),
    "search_backend": Alias("search.backend"),
    "action_agreement": Alias("experimental.action_agreement", "switch"),
    "normalization_stats": Alias("experimental.normalization_stats"),
    "max_retrieved_share": Alias(None, "removed"),
    "min_expert_frame_share": Alias(None, "removed"),
    "context_before": Alias("output.context_before"),
    "context_after": Alias("output.context_after"),
    "image_features": Alias("camera_features.type"),
    "cameras": Alias("camera_features.cameras", "list"),
    "r3m_weights": Alias("camera_features.weights"),
    "resnet_weights": Alias("camera_features.weights"),
    "scratch_size": Alias("camera_features.size"),
    "cache_dir": Alias("camera_features.cache_dir"),
    "image_batch_size": Alias("camera_features.batch_size"),
    "decode_workers": Alias("camera_features.decode_workers"),
    "encoder": Alias("encoder.type"),
    "latent_dim": Alias("encoder.latent_dim"),
    "hidden_dim": Alias("encoder.hidden_dim"),
    "horizon": Alias("encoder.horizon"),
    "lam": Alias("encoder.lam"),
    "wm_steps": Alias("encoder.steps"),
    "wm_batch_size": Alias("encoder.batch_size"),
    "wm_lr": Alias("encoder.lr"),
    "output_repo_id": Alias("output.repo_id"),
    "output_root": Alias("output.root"),
    "force": Alias("output.force", "switch"),
    "reencode": Alias("output.reencode", "switch"),
    "dry_run": Alias("output.dry_run", "switch"),
    "for_unweighted_policy": Alias("output.for_unweighted_policy", "switch"),
    "push_to_hub": Alias("output.push_to_hub", "switch"),
    "private": Alias("output.private", "switch"),
    "branch": Alias("output.branch"),
    "no_progress": Alias("output.progress", "negate"),
}
# Keys that are the same in both spellings (draccus reads them as they are).
SAME = ("device", "seed")


def _complete(keys: dict[str, Any]) -> None:
    """What the old flags left implicit: the camera-feature kind their weights imply (r3m18 was the default
    on a dataset with cameras); an expert folder needs the expert dataset."""
    if "expert.root" in keys and keys.get("expert.type") != "dataset":
        raise SBRError("--expert-root needs --expert-repo-id (the expert dataset's repo id).")
    kind = keys.get("camera_features.type")
    if kind is None and "camera_features.weights" in keys:
        keys["camera_features.type"] = keys.pop("_weights_kind")
    keys.pop("_weights_kind", None)
    if kind != "scratch":
        keys.pop("camera_features.size", None)  # the old --scratch-size was unused for other kinds


def _delta_keys(values: list, where: str) -> dict[str, Any]:
    """``--delta 0.9``, ``--delta auto`` or a dry run's ``--delta 0.9 0.95 auto``."""
    keys: dict[str, Any] = {}
    numbers = [v for v in values if v != "auto"]
    if len(numbers) < len(values):
        keys["experimental.auto_delta"] = True
    if numbers:
        keys["search.delta"] = numbers[0]
    if len(values) > 1:
        keys["output.dry_run_deltas"] = numbers
    return keys


def _check_criterion(values: list, where: str) -> None:
    if values != ["holdout"]:
        raise SBRError(
            f"{where} {' '.join(map(str, values))}: the one δ criterion left is 'holdout' (expert_spread was"
            f" removed: {REMOVED})."
        )


def _weights(kind: str):
    """``--r3m-weights``/``--resnet-weights``: the weights, and the camera-feature kind they imply."""

    def keys(values: list, where: str) -> dict[str, Any]:
        return {"camera_features.weights": values[0], "_weights_kind": kind}

    return keys


def _delta_criterion(values: list, where: str) -> dict[str, Any]:
    _check_criterion(values, where)
    return {}


SPELLINGS = Spellings(
    aliases=ALIASES,
    special={
        "delta": _delta_keys,
        "delta_criterion": _delta_criterion,
        "r3m_weights": _weights("r3m18"),
        "resnet_weights": _weights("resnet18"),
    },
    exclusive={
        "expert.type": "Choose the expert episodes with exactly one of --expert-episodes, --expert-task, "
        "--expert-repo-id or --expert-success-key (or --expert.type)."
    },
    complete=_complete,
    renamed={"--config": "--config_path"},
    removed=REMOVED,
)


def alias_of(arg: str) -> tuple[str, Alias] | None:
    """The old flag ``arg`` names (``--repo-id`` or ``--repo_id``, without ``=value``), if it is one."""
    return SPELLINGS.alias_of(arg)


def translate_argv(argv: list[str]) -> list[str]:
    """``argv`` with every old flag rewritten into dotted ``--key=value`` arguments (others kept as they
    are; ``--config`` becomes ``--config_path``).

    Raises:
        SBRError: A removed flag, an old flag without its value, or two expert rules.
    """
    return _translate_argv(argv, SPELLINGS)


def translate_mapping(values: dict[str, Any], source: str) -> dict[str, Any]:
    """A flat ``--config`` mapping (old flag names with '_' for '-') as the nested mapping of the tree;
    keys that are not old flag names (groups, ``device``, ``seed``) are kept as they are."""
    return _translate_mapping(values, source, SPELLINGS)
