"""The spellings `lerobot-sbr retrieve` had before its draccus config tree, kept so that existing command
lines (``--repo-id user/pour_tea --root DIR --expert-episodes 0-19``) and flat ``--config`` files run as
they are.

Each old flag is one :class:`Alias`: the dotted key it sets, and for a rule or kind flag the ``type`` it
selects (``--expert-episodes X`` is ``--expert.type=episodes --expert.episodes=X``). Command lines are
rewritten into dotted arguments (:func:`translate_argv`), flat files into the nested mapping
(:func:`translate_mapping`); draccus parses the result.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any

from lerobot_sbr.errors import SBRError

REMOVED = (
    "no measured case favoured it (benchmarks/results/README.md keeps the numbers); drop the flag, or use "
    "lerobot-sbr 0.x for the runs that used it"
)


_PLAIN = re.compile(r"[A-Za-z0-9_./+-][A-Za-z0-9_./+=-]*")
_YAML_WORDS = {"null", "~", "true", "false", "yes", "no", "on", "off", "y", "n"}


@dataclass(frozen=True)
class Alias:
    """One old flag.

    Attributes:
        path: The dotted key it sets (None: the flag only selects ``sets``).
        kind: ``value`` (one value), ``list`` (values up to the next flag), ``switch`` (no value: true),
            ``negate`` (no value: false) or ``removed``.
        sets: Dotted keys the flag also sets, e.g. ``{"expert.type": "episodes"}``.
    """

    path: str | None
    kind: str = "value"
    sets: dict[str, str] = field(default_factory=dict)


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


def alias_of(arg: str, aliases: dict[str, Alias] | None = None) -> tuple[str, Alias] | None:
    """The old flag ``arg`` names (``--repo-id`` or ``--repo_id``, without ``=value``), if it is one of
    ``aliases`` (default: retrieve's :data:`ALIASES`)."""
    aliases = ALIASES if aliases is None else aliases
    if not arg.startswith("--") or "." in arg.split("=", 1)[0]:
        return None
    name = arg[2:].split("=", 1)[0].replace("-", "_")
    return (name, aliases[name]) if name in aliases else None


def _values(argv: list[str], i: int, kind: str) -> tuple[list[str], int]:
    """The values of the flag at ``argv[i]`` and the index after them."""
    arg = argv[i]
    if "=" in arg:
        return [arg.split("=", 1)[1]], i + 1
    if kind in ("switch", "negate"):
        return [], i + 1
    end = i + 1
    while end < len(argv) and not (argv[end].startswith("--") and len(argv[end]) > 2):
        end += 1
        if kind != "list":
            break
    if end == i + 1:
        raise SBRError(f"{arg} needs a value.")
    return argv[i + 1 : end], end


def translate_argv(argv: list[str], aliases: dict[str, Alias] | None = None) -> list[str]:
    """``argv`` with every old flag rewritten into dotted ``--key=value`` arguments (others kept as they
    are; ``--config`` becomes ``--config_path``).

    ``aliases`` is another command's map of old flags (default: retrieve's :data:`ALIASES`); the rules tied
    to retrieve's own flag names (δ, the expert rule, the camera weights) only touch those names.

    Raises:
        SBRError: A removed flag, an old flag without its value, or two expert rules.
    """
    keys: dict[str, Any] = {}
    out: list[str] = []
    i = 0
    while i < len(argv):
        arg = argv[i]
        if arg == "--config" or arg.startswith("--config="):
            out.append(arg.replace("--config", "--config_path", 1))
            i += 1
            continue
        found = alias_of(arg, aliases)
        if found is None:
            out.append(arg)
            i += 1
            continue
        name, alias = found
        values, i = _values(argv, i, alias.kind)
        _set(keys, name, alias, values, f"--{name.replace('_', '-')}")
    _complete(keys)
    return [f"--{key}={_text(value)}" for key, value in keys.items()] + out


def translate_mapping(
    values: dict[str, Any], source: str, aliases: dict[str, Alias] | None = None
) -> dict[str, Any]:
    """A flat ``--config`` mapping (old flag names with '_' for '-') as the nested mapping of the tree;
    keys that are not old flag names (groups, ``device``, ``seed``) are kept as they are. ``aliases`` as
    in :func:`translate_argv`."""
    aliases = ALIASES if aliases is None else aliases
    keys: dict[str, Any] = {}
    nested: dict[str, Any] = {}
    for name, value in values.items():
        if name not in aliases or isinstance(
            value, dict
        ):  # "search": {...} is the group, "search": "trace" the old flag
            nested[name] = value
            continue
        if value is None:
            continue
        alias = aliases[name]
        if alias.kind in ("switch", "negate"):
            if not isinstance(value, bool):
                raise SBRError(
                    f"{source}: {name!r} must be true or false, got {type(value).__name__} {value!r}."
                )
            items = [] if value else None
        else:
            items = value if isinstance(value, list) and alias.kind == "list" else [value]
        if items is None:
            continue
        _set(keys, name, alias, items, f"{source}: {name!r}")
    _complete(keys)
    for key, value in keys.items():
        node = nested
        *parents, last = key.split(".")
        for parent in parents:
            node = node.setdefault(parent, {})
            if not isinstance(node, dict):
                raise SBRError(f"{source}: {parent!r} must be a mapping, got {node!r}.")
        node[last] = value
    return nested


def _set(keys: dict[str, Any], name: str, alias: Alias, values: list, where: str) -> None:
    """Adds what one old flag sets to ``keys`` (dotted key -> value)."""
    if alias.kind == "removed":
        raise SBRError(f"{where} was removed: {REMOVED}.")
    if name == "delta":
        keys.update(_delta_keys(values, where))
        return
    if name == "delta_criterion":
        _check_criterion(values, where)
        return
    rule = alias.sets.get("expert.type")
    if rule and keys.get("expert.type", rule) != rule:
        raise SBRError(
            "Choose the expert episodes with exactly one of --expert-episodes, --expert-task, "
            "--expert-repo-id or --expert-success-key (or --expert.type)."
        )
    keys.update(alias.sets)
    if name in ("r3m_weights", "resnet_weights"):
        keys["_weights_kind"] = "r3m18" if name == "r3m_weights" else "resnet18"
    if alias.kind == "switch":
        keys[alias.path] = True
    elif alias.kind == "negate":
        keys[alias.path] = False
    else:
        keys[alias.path] = list(values) if alias.kind == "list" else values[0]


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


def _text(value: Any) -> str:
    """A value as draccus reads it from the command line (lists in YAML's flow style)."""
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, list):
        return "[" + ",".join(_text(v) for v in value) + "]"
    text = str(value)
    if _PLAIN.fullmatch(text) and text.lower() not in _YAML_WORDS:
        return text  # choices (--expert.type) are checked before YAML reads the value: they stay as typed
    return (
        "'" + text.replace("'", "''") + "'"
    )  # YAML's quoted string; draccus converts it to the field's type
