"""The engine is arrays in, arrays out: importing it must not import LeRobot or the I/O layers."""

from __future__ import annotations

import ast
import json
import pkgutil
import re
import subprocess
import sys
from pathlib import Path

import lerobot_sbr.engine

ENGINE_MODULES = sorted(
    f"lerobot_sbr.engine.{m.name}" for m in pkgutil.iter_modules(lerobot_sbr.engine.__path__)
)
FORBIDDEN = (
    "lerobot",
    "lerobot_sbr.datasets",
    "lerobot_sbr.retrieve",
    "lerobot_sbr.inspection",
    "lerobot_sbr.policies",
    "lerobot_sbr.sim",
    "lerobot_sbr.frozen_encoders",
)


def test_engine_imports_no_lerobot():
    assert len(ENGINE_MODULES) >= 6  # standardize, world_model(_training), search, segments, ilid
    code = (
        "import json, sys\n"
        + "".join(f"import {m}\n" for m in ENGINE_MODULES)
        + "print(json.dumps(sorted(sys.modules)))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    loaded = json.loads(out.strip().splitlines()[-1])
    bad = [m for m in loaded if any(m == f or m.startswith(f + ".") for f in FORBIDDEN)]
    assert bad == [], f"lerobot_sbr.engine imports {bad}"


def test_forbidden_prefixes_are_real_modules():
    # The check above would pass vacuously if a forbidden name were misspelt.
    out = subprocess.run(
        [sys.executable, "-c", "import lerobot, lerobot_sbr.datasets.reading, lerobot_sbr.cli; print('ok')"],
        capture_output=True,
        text=True,
    )
    assert out.stdout.strip() == "ok", out.stderr


def _engine_imports(module: str) -> set[str]:
    """The engine modules ``module`` imports anywhere in its source (function-level imports included)."""
    import ast
    import importlib.util

    tree = ast.parse(open(importlib.util.find_spec(module).origin).read())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
    return {n for n in names if n in ENGINE_MODULES}


def test_engine_modules_import_no_circle():
    graph = {m: _engine_imports(m) for m in ENGINE_MODULES}
    assert "lerobot_sbr.engine.distances" in graph["lerobot_sbr.engine.faiss_search"]  # it sees imports

    def reaches(start: str, target: str, seen: set[str]) -> bool:
        return any(n == target or (n not in seen and reaches(n, target, seen | {n})) for n in graph[start])

    circles = [m for m in ENGINE_MODULES if reaches(m, m, {m})]
    assert circles == [], f"import circles through {circles}"


# A command-line flag in a string: `--name`, `--group.key`, `--snake_case`, `--kebab-case`.
FLAG = re.compile(r"(?<![\w-])--[a-z][a-z0-9]*(?:[._-][a-z0-9]+)*")
# Flags of other programs that these layers spell out in full commands: LeRobot's v2.1 -> v3.0 converter.
OTHER_PROGRAMS = {"lerobot_sbr/datasets/format_versions.py": {"--repo-id", "--root", "--push-to-hub"}}
# The dataset card is the output's documentation, not a message: its lerobot-train commands and how the
# output was written (and can be written again) name flags on purpose.
DOCUMENTS = {"lerobot_sbr/datasets/dataset_card.py"}


def _docstrings(tree: ast.AST) -> set[int]:
    """The ids of the module, class and function docstring nodes of ``tree``."""
    ids = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                ids.add(id(body[0].value))
    return ids


def flags_in_strings(path: Path) -> list[tuple[int, str]]:
    """``(line, flag)`` of each flag in a string literal of ``path`` (f-strings included), docstrings aside,
    sorted."""
    tree = ast.parse(path.read_text())
    skip = _docstrings(tree)
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in skip:
            found += [(node.lineno, flag) for flag in FLAG.findall(node.value)]
    return sorted(found)


def io_layer_modules() -> list[Path]:
    root = Path(lerobot_sbr.engine.__file__).parents[1]
    return sorted([*(root / "datasets").glob("*.py"), *(root / "engine").glob("*.py")])


def test_flags_in_strings_are_found(tmp_path):
    # The check below would pass vacuously if the search missed f-strings or matched docstrings.
    sample = tmp_path / "sample.py"
    sample.write_text(
        '"""Module doc: --doc."""\n\n\ndef f(x):\n    """--also-doc."""\n'
        '    raise ValueError(f"bad {x}; pass --dataset.root or --exclude-episodes")\n\n\n'
        'MESSAGE = "use --wm_lr, not a-- or x--y"\n'
    )
    assert flags_in_strings(sample) == [(6, "--dataset.root"), (6, "--exclude-episodes"), (9, "--wm_lr")]


def test_the_io_layer_names_no_command_line_flag():
    """Messages of lerobot_sbr.datasets and lerobot_sbr.engine name parameters; the command layer words
    them with the flag that gave each (lerobot_sbr/retrieve/input_errors.py)."""
    root = Path(lerobot_sbr.engine.__file__).parents[2]
    modules = io_layer_modules()
    assert len(modules) > 20 and any(p.name == "reading.py" for p in modules)
    named = {}
    for path in modules:
        relative = path.relative_to(root).as_posix()
        if relative in DOCUMENTS:
            continue
        allowed = OTHER_PROGRAMS.get(relative, set())
        flags = [(line, flag) for line, flag in flags_in_strings(path) if flag not in allowed]
        if flags:
            named[relative] = flags
    assert named == {}, f"flags named in the I/O layer's strings: {named}"
