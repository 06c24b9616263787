"""Old flag spellings of a command, rewritten into the dotted keys of its draccus config tree.

Each old flag is one :class:`Alias`: the dotted key it sets, and for a flag that picks a choice the ``type``
it selects (``retrieve --expert-episodes X`` is ``--expert.type=episodes --expert.episodes=X``). A command's
:class:`Spellings` holds its aliases and what they leave to the command (flags with their own rules, the
keys only one flag may choose, a positional argument). Command lines are rewritten into dotted arguments
(:func:`translate_argv`), flat config files into the nested mapping (:func:`translate_mapping`); draccus
parses the result.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from lerobot_sbr.errors import SBRError

_PLAIN = re.compile(r"[A-Za-z0-9_./+-][A-Za-z0-9_./+=-]*")
_YAML_WORDS = {"null", "~", "true", "false", "yes", "no", "on", "off", "y", "n"}

# The keys set so far (dotted key -> value), filled in by each flag.
Keys = dict[str, Any]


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


@dataclass(frozen=True)
class Spellings:
    """A command's old flags and the rules they follow.

    Attributes:
        aliases: Old flag name (``_`` for ``-``) -> its alias.
        special: Flags with their own rule: name -> function of (values, where the flag was read) that
            returns the keys the flag sets (``retrieve --delta 0.9 auto``).
        exclusive: Keys of ``Alias.sets`` that only one flag may choose -> the message when two differ.
        complete: Checks and completes the keys once every flag is read (what the old flags left
            implicit), in place.
        renamed: Old flag -> the flag draccus reads as it is (``--config`` -> ``--config_path``).
        positional: The dotted key a bare argument sets (``inspect OUTPUT``), if the command took one.
        removed: Why a ``removed`` flag is gone, and what to do instead.
    """

    aliases: dict[str, Alias]
    special: dict[str, Callable[[list, str], Keys]] = field(default_factory=dict)
    exclusive: dict[str, str] = field(default_factory=dict)
    complete: Callable[[Keys], None] | None = None
    renamed: dict[str, str] = field(default_factory=dict)
    positional: str | None = None
    removed: str = "drop the flag"

    def alias_of(self, arg: str) -> tuple[str, Alias] | None:
        """The old flag ``arg`` names (``--repo-id`` or ``--repo_id``, without ``=value``), if it is one."""
        if not arg.startswith("--") or "." in arg.split("=", 1)[0]:
            return None
        name = arg[2:].split("=", 1)[0].replace("-", "_")
        return (name, self.aliases[name]) if name in self.aliases else None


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


def _renamed(arg: str, renamed: dict[str, str]) -> str | None:
    """``arg`` with a renamed flag's new name (``--config=x`` -> ``--config_path=x``), if it is one."""
    flag = arg.split("=", 1)[0]
    return arg.replace(flag, renamed[flag], 1) if flag in renamed else None


def _set_positional(keys: Keys, spellings: Spellings, arg: str) -> None:
    if spellings.positional in keys:
        raise SBRError(
            f"Unexpected argument {arg!r}: {keys[spellings.positional]!r} is already the "
            f"--{spellings.positional}; give one, and every option as --name value."
        )
    keys[spellings.positional] = arg


def translate_argv(argv: list[str], spellings: Spellings) -> list[str]:
    """``argv`` with every old flag (and the positional argument) rewritten into dotted ``--key=value``
    arguments; other arguments are kept as they are, after them (so that they win).

    Raises:
        SBRError: A removed flag, an old flag without its value, two flags choosing differently, or two
            positional arguments.
    """
    keys: Keys = {}
    out: list[str] = []
    i, value_due = 0, False  # value_due: the previous kept argument is a `--key` waiting for its value
    while i < len(argv):
        arg = argv[i]
        found = spellings.alias_of(arg)
        if found is not None:
            name, alias = found
            values, i = _values(argv, i, alias.kind)
            set_alias(keys, spellings, name, alias, values, f"--{name.replace('_', '-')}")
            value_due = False
            continue
        if spellings.positional and not arg.startswith("-") and not value_due:
            _set_positional(keys, spellings, arg)
        else:
            out.append(_renamed(arg, spellings.renamed) or arg)
            value_due = arg.startswith("--") and "=" not in arg
        i += 1
    if spellings.complete is not None:
        spellings.complete(keys)
    return [f"--{key}={_text(value)}" for key, value in keys.items()] + out


def translate_mapping(values: dict[str, Any], source: str, spellings: Spellings) -> dict[str, Any]:
    """A flat config mapping (old flag names with '_' for '-') as the nested mapping of the tree; keys that
    are not old flag names (groups, keys shared by both spellings) are kept as they are.

    Raises:
        SBRError: A removed flag, a switch that is not true or false, or two flags choosing differently.
    """
    keys: Keys = {}
    nested: dict[str, Any] = {}
    for name, value in values.items():
        if name not in spellings.aliases or isinstance(value, dict):  # a group of the same name
            nested[name] = value
            continue
        if value is None:
            continue
        alias = spellings.aliases[name]
        if alias.kind in ("switch", "negate"):
            if not isinstance(value, bool):
                raise SBRError(
                    f"{source}: {name!r} must be true or false, got {type(value).__name__} {value!r}."
                )
            if not value:
                continue
            items = []
        else:
            items = value if isinstance(value, list) and alias.kind == "list" else [value]
        set_alias(keys, spellings, name, alias, items, f"{source}: {name!r}")
    if spellings.complete is not None:
        spellings.complete(keys)
    return _nest(keys, nested, source)


def _nest(keys: Keys, nested: dict[str, Any], source: str) -> dict[str, Any]:
    """``nested`` with each dotted key of ``keys`` set in its group (in place; returned)."""
    for key, value in keys.items():
        node = nested
        *parents, last = key.split(".")
        for parent in parents:
            node = node.setdefault(parent, {})
            if not isinstance(node, dict):
                raise SBRError(f"{source}: {parent!r} must be a mapping, got {node!r}.")
        node[last] = value
    return nested


def set_alias(keys: Keys, spellings: Spellings, name: str, alias: Alias, values: list, where: str) -> None:
    """Adds what one old flag sets to ``keys`` (dotted key -> value).

    Raises:
        SBRError: The flag was removed, or it chooses otherwise than an earlier flag did.
    """
    if alias.kind == "removed":
        raise SBRError(f"{where} was removed: {spellings.removed}.")
    if name in spellings.special:
        keys.update(spellings.special[name](values, where))
        return
    for key, value in alias.sets.items():
        if keys.get(key, value) != value:
            raise SBRError(
                spellings.exclusive.get(key, f"{where} contradicts an earlier flag ({key}={keys[key]}).")
            )
    keys.update(alias.sets)
    if alias.path is None:
        return
    if alias.kind == "switch":
        keys[alias.path] = True
    elif alias.kind == "negate":
        keys[alias.path] = False
    else:
        keys[alias.path] = list(values) if alias.kind == "list" else values[0]


def _text(value: Any) -> str:
    """A value as draccus reads it from the command line (lists in YAML's flow style)."""
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, list):
        return "[" + ",".join(_text(v) for v in value) + "]"
    text = str(value)
    if _PLAIN.fullmatch(text) and text.lower() not in _YAML_WORDS:
        return text  # choices (--expert.type) are checked before YAML reads the value: they stay as typed
    # YAML's quoted string; draccus converts it to the field's type.
    return "'" + text.replace("'", "''") + "'"
