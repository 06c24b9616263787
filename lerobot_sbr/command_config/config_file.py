"""``--config_path`` files of a command's draccus config tree: JSON, or YAML for ``.yaml``/``.yml``.

The file is the config tree as a nested mapping (``{"dataset": {"repo_id": ...}, "search": {"delta":
0.9}}``); a flat file of the command's old flag names (``{"repo_id": ..., "delta": 0.9}``) is read too.
Before draccus sees it, each value is checked against its field's type (JSON types, no conversion from text,
so ``"force": "false"`` is an error rather than true), and relative paths are made relative to the file's
folder.
"""

from __future__ import annotations

import json
import types
import typing
from dataclasses import dataclass, fields, is_dataclass
from pathlib import Path
from typing import Any

import draccus

from lerobot_sbr.command_config.spellings import Spellings, translate_mapping
from lerobot_sbr.errors import SBRError

_TYPE_NAMES = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}
_EXAMPLES = {bool: True, int: 10, float: 0.9, str: "text"}


@dataclass(frozen=True)
class ConfigFileKeys:
    """How a command reads its config files.

    Attributes:
        cls: The config tree's root dataclass.
        prog: The command (``lerobot-sbr retrieve``), for messages.
        spellings: Its old flag names, allowed as flat keys.
        path_keys: Dotted keys that hold a folder: relative to the file's folder.
        file_or_repo_keys: Dotted keys that hold a local file or a hub repo id: resolved like ``path_keys``
            only when the file exists.
        flag: How messages name the file's flag.
        example: A small file of this tree, for messages.
    """

    cls: type
    prog: str
    spellings: Spellings
    path_keys: tuple[str, ...] = ()
    file_or_repo_keys: tuple[str, ...] = ()
    flag: str = "--config_path"
    example: str = '{"search": {"delta": 0.9}}'


def load(path: Path, flag: str = "--config_path") -> Any:
    """The parsed JSON or YAML of a config file.

    Raises:
        SBRError: The file cannot be read or parsed.
    """
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise SBRError(f"Cannot read {flag} {path}: {e}. Check the path and its permissions.") from e
    if path.suffix.lower() in (".yaml", ".yml"):
        import yaml

        try:
            return yaml.safe_load(text)
        except yaml.YAMLError as e:
            raise SBRError(f"Cannot read {flag} {path}: it is not valid YAML ({e}).") from e
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise SBRError(
            f"Cannot read {flag} {path}: it is not valid JSON ({e}); name it .yaml for YAML."
        ) from e


def _optional(hint: Any) -> tuple[Any, bool]:
    """``X | None`` as (X, True); other hints as (hint, False)."""
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    if typing.get_origin(hint) in (typing.Union, types.UnionType) and len(args) < len(typing.get_args(hint)):
        return args[0], True
    return hint, False


def _choice_class(base: type, value: dict, key: str, where: str) -> type:
    """The registered subclass a mapping's ``type`` names (or the base's default)."""
    name = value.get("type", base.default_choice_name())
    registry = base._choice_registry
    if name not in registry:
        choices = ", ".join(registry)
        raise SBRError(f"{where}: {key + '.type'!r} must be one of {choices}, got {name!r}.")
    return registry[name]


def _check_item(value: Any, hint: Any, key: str, where: str) -> Any:
    """One scalar checked against its field's type (ints pass as floats)."""
    if typing.get_origin(hint) is typing.Literal:
        if value not in typing.get_args(hint):
            raise SBRError(f"{where}: {key!r} must be one of {list(typing.get_args(hint))}, got {value!r}.")
        return value
    ok = {
        bool: isinstance(value, bool),
        int: isinstance(value, int) and not isinstance(value, bool),
        float: isinstance(value, (int, float)) and not isinstance(value, bool),
        str: isinstance(value, str),
    }.get(hint, True)
    if not ok:
        raise SBRError(
            f"{where}: {key!r} must be {_TYPE_NAMES[hint]}, got {type(value).__name__} {value!r}. Write it "
            f"without quotes/brackets, e.g. {json.dumps({key.rsplit('.', 1)[-1]: _EXAMPLES[hint]})}."
        )
    return float(value) if hint is float else value


def _check(cls: type, values: Any, prefix: str, where: str, prog: str) -> dict:
    """``values`` checked against the dataclass ``cls`` (a null is None for an optional field, the default
    for any other)."""
    if not isinstance(values, dict):
        raise SBRError(f"{where}: {prefix or 'the file'!r} must be a mapping, got {values!r}.")
    if issubclass(cls, draccus.ChoiceRegistry) and cls._choice_registry:
        cls = _choice_class(cls, values, prefix, where)
    hints = typing.get_type_hints(cls)
    names = {f.name for f in fields(cls)}
    checked = {}
    for name, value in values.items():
        key = f"{prefix}.{name}" if prefix else name
        if name == "type" and issubclass(cls, draccus.ChoiceRegistry):
            checked[name] = value
            continue
        if name not in names:
            raise SBRError(
                f"{where}: unknown key {key!r}; keys are the config tree's fields or the old flag names "
                f"with '_' for '-' (`{prog} --help` lists the fields)."
            )
        if value is not None:
            checked[name] = _check_value(value, hints[name], key, where, prog)
        elif _optional(hints[name])[1]:
            checked[name] = None  # as `--key=null` on the command line
    return checked


def check_mapping(cls: type, values: Any, where: str, prog: str) -> dict[str, Any]:
    """``values``, a nested mapping of the config tree ``cls``, type-checked as a config file's are (e.g. a
    benchmark config's part of the tree).

    Raises:
        SBRError: Not a mapping, an unknown key or a value of the wrong type; the message starts with
            ``where`` and points at ``prog --help``.
    """
    return _check(cls, values, "", where, prog)


def _check_value(value: Any, hint: Any, key: str, where: str, prog: str) -> Any:
    hint, _ = _optional(hint)
    if isinstance(hint, type) and is_dataclass(hint):
        return _check(hint, value, key, where, prog)
    if typing.get_origin(hint) is list:
        items = value if isinstance(value, list) else [value]
        if not items:
            raise SBRError(f"{where}: {key!r} is an empty list; give at least one value.")
        return [_check_item(v, typing.get_args(hint)[0], key, where) for v in items]
    return _check_item(value, hint, key, where)


def _resolve(values: dict, key: str, folder: Path, always: bool) -> None:
    """Makes the path at dotted ``key`` of ``values`` relative to ``folder`` (in place)."""
    *parents, last = key.split(".")
    node = values
    for parent in parents:
        node = node.get(parent)
        if not isinstance(node, dict):
            return
    if last not in node:
        return

    def resolve(text: str) -> str:
        path = Path(text).expanduser()
        if path.is_absolute() or not (always or (folder / path).exists()):
            return str(path) if path.is_absolute() else text
        return str(folder / path)

    value = node[last]
    node[last] = [resolve(v) for v in value] if isinstance(value, list) else resolve(value)


def read_config_file(path: str | Path, how: ConfigFileKeys) -> dict[str, Any]:
    """The nested, type-checked values of a ``--config_path`` file, with relative paths resolved against
    the file's folder.

    Raises:
        SBRError: The file cannot be read, is not a mapping, has an unknown key or a value of the wrong
            type.
    """
    path = Path(path)
    where = f"{how.flag} {path}"
    values = load(path, how.flag)
    if not isinstance(values, dict):
        kind = "YAML mapping" if path.suffix.lower() in (".yaml", ".yml") else "JSON object"
        raise SBRError(
            f"{where} must hold a {kind} of config values, like {how.example} (it holds a "
            f"{type(values).__name__})."
        )
    values = _check(how.cls, translate_mapping(values, where, how.spellings), "", where, how.prog)
    folder = path.resolve().parent
    for key in how.path_keys:
        _resolve(values, key, folder, always=True)
    for key in how.file_or_repo_keys:
        _resolve(values, key, folder, always=False)
    return values
