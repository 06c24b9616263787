"""Warnings for `retrieve` keys that do nothing in the run they were given to: a user who typed a flag
expects it to change something, or to be told why it does not.

Only what the config tree still allows is checked: a key of one choice (``--method.threshold`` of
``--method.type=ilid``, ``--encoder.steps`` of a trained encoder) cannot be given to another, draccus
refuses it. Each warning names the dotted key and its old spelling (``--priors.tasks (--prior-tasks)``).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Mapping
from typing import Any

from lerobot_sbr.retrieve.config import RetrieveConfig
from lerobot_sbr.retrieve.legacy import ALIASES, alias_of

logger = logging.getLogger(__name__)

# The old --delta-criterion sets no key (holdout is the one criterion left); it is given as this name.
DELTA_CRITERION = "delta_criterion"


# Dotted key -> (whether the key does nothing with this config, why). Checked only for keys given (on the
# command line or in --config_path), so a default never warns.
UNUSED_WHEN: dict[str, tuple[Callable[[RetrieveConfig], bool], str]] = {
    "priors.tasks": (
        lambda c: not c.priors.repo_ids,
        "it chooses which episodes of the priors to retrieve from, and no --priors.repo_ids "
        "(--prior-repo-id) is given (every imperfect episode of the source is always used)",
    ),
    DELTA_CRITERION: (
        lambda c: not c.experimental.auto_delta,
        "it is how --delta auto (--experimental.auto_delta=true) chooses δ, and δ is given ({delta}); pass "
        "--delta auto to use it",
    ),
    "output.branch": (
        lambda c: not c.output.push_to_hub,
        "it is the hub branch --output.push_to_hub uploads to, and the output is only written locally",
    ),
    "output.private": (
        lambda c: not c.output.push_to_hub,
        "it makes the hub repo --output.push_to_hub creates private, and the output is only written locally",
    ),
    "dataset.revision": (
        lambda c: c.dataset.root is not None,
        "LeRobot reads the local --dataset.root {root} as it is and downloads nothing; drop --dataset.root "
        "(--root) to read that hub revision",
    ),
    "output.context_before": (
        lambda c: c.output.for_unweighted_policy,
        "--output.for_unweighted_policy (--for-unweighted-policy) writes no context frames",
    ),
    "output.context_after": (
        lambda c: c.output.for_unweighted_policy,
        "--output.for_unweighted_policy (--for-unweighted-policy) writes no context frames",
    ),
}

# Dotted key -> its old flag (the first alias that sets it; an alias without a key by its own name).
OLD_FLAGS: dict[str, str] = {
    key: "--" + name.replace("_", "-")
    for name, alias in reversed(ALIASES.items())
    for key in [alias.path or name]
}


def flag_names(key: str) -> str:
    """How a key is named in a warning: ``--priors.tasks (--prior-tasks)``; an old flag without a key of
    its own by its old name alone."""
    if key == DELTA_CRITERION:
        return OLD_FLAGS[key]
    old = OLD_FLAGS.get(key)
    return f"--{key} ({old})" if old else f"--{key}"


def given_keys(argv: Iterable[str], file_values: Mapping[str, Any] | None = None) -> set[str]:
    """The dotted keys ``argv`` (before or after :func:`~.legacy.translate_argv`) and a ``--config_path``
    file's nested values set, plus :data:`DELTA_CRITERION` when the old ``--delta-criterion`` is given."""
    keys = set()
    for arg in argv:
        if not arg.startswith("--"):
            continue
        found = alias_of(arg)
        if found is not None:
            name, alias = found
            keys.add(alias.path or name)
        elif "." in arg.split("=", 1)[0]:
            keys.add(arg[2:].split("=", 1)[0])
    keys |= _dotted(file_values or {})
    return keys


def _dotted(values: Mapping[str, Any], prefix: str = "") -> set[str]:
    keys = set()
    for name, value in values.items():
        key = f"{prefix}{name}"
        keys |= _dotted(value, f"{key}.") if isinstance(value, Mapping) else {key}
    return keys


def unused_flag_warnings(config: RetrieveConfig, given: set[str]) -> list[str]:
    """One sentence per key in ``given`` that does nothing with ``config``, naming it and why."""
    delta = f"--search.delta={config.search.delta:g}"
    messages = []
    for key, (unused, why) in UNUSED_WHEN.items():
        if key in given and unused(config):
            text = why.format(delta=delta, root=config.dataset.root)
            messages.append(f"{flag_names(key)} does nothing here: {text}.")
    return messages


def warn_unused_flags(config: RetrieveConfig, given: set[str]) -> list[str]:
    """Logs a warning for each key in ``given`` that does nothing with ``config``; returns the messages."""
    messages = unused_flag_warnings(config, given)
    for message in messages:
        logger.warning(message)
    return messages
