"""Hostile input, one test (mostly generated) per defect class: every user or environment error is exit 2
with one message naming the problem and the fix, never a traceback; nothing written is lost; staging
folders never outlive their run."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import signal
import subprocess
import sys
import time
import types
import typing
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from conftest import Toy, leftovers, tree_hashes
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lerobot_sbr.errors import SBRError
from lerobot_sbr.retrieve.command import parse_config
from lerobot_sbr.retrieve.config import SCRATCH_SIZE_MAX, RetrieveConfig
from lerobot_sbr.retrieve.config_file import read_config_file
from lerobot_sbr.retrieve.legacy import ALIASES

EXPERTS = ["--expert-episodes", "0-2"]
FUNCTION_SCOPED = [HealthCheck.function_scoped_fixture]


def assert_one_message(result, *words: str, command: str = "retrieve") -> None:
    """Exit 2, exactly one non-empty line on stderr (the error) holding every word, no traceback."""
    assert result.rc == 2, (result.rc, result.out, result.err)
    lines = [
        line for line in result.err.splitlines() if line.strip() and not line.startswith(("INFO", "WARN"))
    ]
    assert len(lines) == 1 and lines[0].startswith(f"lerobot-sbr {command}: error:"), result.err
    assert "Traceback" not in result.err
    missing = [w for w in words if w.lower() not in result.err.lower()]
    assert not missing, f"{missing} not in: {result.err}"


def retrieve(cli, fast_args, source: Toy, out, *args):
    return cli(["retrieve", *source.args(), *args, "--output-root", out, *fast_args])


def dead_pid() -> int:
    """The id of a process that has exited."""
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


# 1. --config values are type-checked against the field's type (generated over every field of the tree).
# ------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Leaf:
    """One field of the config tree: its dotted key, its type, and the ``type`` of each choice above it."""

    key: str
    type: object
    choices: tuple[tuple[str, str], ...] = ()

    def mapping(self, value) -> dict:
        """A nested config mapping that sets this field to ``value``."""
        root: dict = {}
        node = root
        *parents, last = self.key.split(".")
        for i, parent in enumerate(parents):
            node = node.setdefault(parent, {})
            prefix = ".".join(parents[: i + 1])
            for where, name in self.choices:
                if where == prefix:
                    node["type"] = name
        node[last] = value
        return root


def _leaves(cls=RetrieveConfig, prefix: str = "", choices: tuple = ()) -> list[Leaf]:
    import draccus

    out = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if typing.get_origin(hint) in (typing.Union, types.UnionType):
            hint = args[0]
        key = f"{prefix}.{f.name}" if prefix else f.name
        if isinstance(hint, type) and issubclass(hint, draccus.ChoiceRegistry) and hint._choice_registry:
            for name, sub in hint._choice_registry.items():
                out += _leaves(sub, key, (*choices, (key, name)))
        elif isinstance(hint, type) and dataclasses.is_dataclass(hint):
            out += _leaves(hint, key, choices)
        else:
            out.append(Leaf(key, hint, choices))
    return list({(leaf.key, leaf.choices): leaf for leaf in out}.values())


LEAVES = _leaves()


def _item(hint):
    """The element type of a field's type and whether it is a list (``list[float] | None``: float, True)."""
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    if typing.get_origin(hint) in (typing.Union, types.UnionType) and len(args) == 1:
        hint = args[0]
    if typing.get_origin(hint) is list:
        return typing.get_args(hint)[0], True
    return hint, False


_WRONG = {
    bool: st.one_of(st.text(max_size=5), st.integers(), st.floats(allow_nan=False), st.lists(st.booleans())),
    int: st.one_of(
        st.text(max_size=5),
        st.booleans(),
        st.floats().filter(lambda f: not f.is_integer()),
        st.lists(st.integers(), max_size=2),
    ),
    float: st.one_of(st.text(max_size=5), st.booleans(), st.lists(st.floats(), min_size=1, max_size=2)),
    str: st.one_of(
        st.integers(), st.booleans(), st.floats(), st.lists(st.integers(), min_size=1, max_size=3)
    ),
}


def _wrong_values(leaf: Leaf):
    item, is_list = _item(leaf.type)
    if typing.get_origin(item) is typing.Literal:
        words = typing.get_args(item)
        return st.one_of(st.text(max_size=5).filter(lambda t: t not in words), st.integers(), st.booleans())
    strategy = _WRONG[item]
    if is_list:  # a list field takes one value too, so a wrong item inside a list or alone
        strategy = st.one_of(
            strategy.filter(lambda v: not isinstance(v, list)), st.lists(_WRONG[item], min_size=1)
        )
        if item is str:
            strategy = st.one_of(
                st.integers(), st.booleans(), st.lists(st.integers(), min_size=1, max_size=3)
            )
    return strategy


@settings(max_examples=200, deadline=None, suppress_health_check=FUNCTION_SCOPED)
@given(data=st.data())
def test_config_values_of_the_wrong_type_name_the_key(tmp_path, data):
    leaf = data.draw(st.sampled_from(LEAVES))
    value = data.draw(_wrong_values(leaf))
    path = tmp_path / "c.json"
    path.write_text(json.dumps(leaf.mapping(value)))
    with pytest.raises(SBRError, match=re.escape(repr(leaf.key))):
        read_config_file(path)


@pytest.mark.parametrize(
    ("values", "key"),
    [
        ({"force": "false"}, "force"),
        ({"k": "ten"}, "search.k"),
        ({"wm_steps": 1.5}, "encoder.steps"),
        ({"root": 5}, "dataset.root"),
        ({"expert_episodes": [0, 1, 2]}, "expert.episodes"),
        ({"delta": "0.9"}, "search.delta"),
        ({"no_progress": "yes"}, "no_progress"),
        ({"search": {"k": "ten"}}, "search.k"),
        ({"output": {"force": "false"}}, "output.force"),
    ],
)
def test_config_examples_fail_cleanly(cli, tmp_path, values, key):
    path = tmp_path / "c.json"
    path.write_text(json.dumps({"repo_id": "me/data", **values}))
    assert_one_message(cli(["retrieve", "--config", path]), repr(key))
    assert_one_message(cli(["retrieve", "--config_path", path]), repr(key))


def test_config_top_level_array_and_yaml(cli, tmp_path):
    path = tmp_path / "c.json"
    path.write_text("[1, 2]")
    assert_one_message(cli(["retrieve", "--config", path]), "json object")
    yaml_path = tmp_path / "sub" / "c.yaml"
    yaml_path.parent.mkdir()
    yaml_path.write_text("repo_id: me/data\nroot: data\ndelta: [0.9, 0.95]\nforce: true\nk: 3\n")
    values = read_config_file(yaml_path)
    assert values["dataset"]["root"] == str(yaml_path.parent.resolve() / "data")  # relative to the file
    assert values["search"]["delta"] == 0.9 and values["output"]["dry_run_deltas"] == [0.9, 0.95]
    assert values["output"]["force"] is True and values["search"]["k"] == 3
    nested = tmp_path / "nested.yaml"
    nested.write_text("dataset: {repo_id: me/data, root: data}\nsearch: {k: 3}\noutput: {force: true}\n")
    values = read_config_file(nested)
    assert values["dataset"]["root"] == str(tmp_path.resolve() / "data") and values["search"]["k"] == 3


# ------------------------------------------------------------------------------------------------------
# 2. No prefix matching, in either spelling; the old --snake_case spellings are accepted.
# ------------------------------------------------------------------------------------------------------


def _old_argv(name: str, alias) -> list[str]:
    if alias.kind in ("switch", "negate"):
        return [name]
    value = {"method": "sbr", "search": "trace", "encoder": "none", "image_features": "none"}.get(
        name.lstrip("-").replace("-", "_"), "3"
    )
    return [name, value]


@pytest.mark.parametrize("name", [n for n, a in ALIASES.items() if a.kind != "removed"])
def test_abbreviations_are_refused_and_snake_case_accepted(name):
    from lerobot_sbr.retrieve.legacy import translate_argv

    alias = ALIASES[name]
    dash, snake = "--" + name.replace("_", "-"), "--" + name
    exact = (
        {"--" + n for n in ALIASES} | {"--" + n.replace("_", "-") for n in ALIASES} | {"--device", "--seed"}
    )
    for prefix in (dash[:n] for n in range(4, len(dash)) if dash[:n] not in exact):
        with pytest.raises(SBRError):  # unrecognized, or a group's config file (--output) that is not there
            parse_config(["--repo-id", "me/data", *_old_argv(prefix, alias)])

    def translated(argv):
        try:
            return translate_argv(argv)
        except SBRError as e:  # --expert-root alone: the same message in both spellings
            return str(e)

    assert translated(_old_argv(snake, alias)) == translated(_old_argv(dash, alias))
    assert translated(_old_argv(snake, alias)) != _old_argv(snake, alias)


@pytest.mark.parametrize(
    "leaf", [leaf for leaf in LEAVES if leaf.key.count(".") == 1], ids=lambda leaf: leaf.key
)
def test_dotted_keys_are_not_abbreviated(leaf):
    keys = {"--" + other.key for other in LEAVES} | {"--" + other.key.split(".")[0] for other in LEAVES}
    name = "--" + leaf.key
    for prefix in (name[:n] for n in range(name.index(".") + 2, len(name)) if name[:n] not in keys):
        with pytest.raises(SBRError, match="unrecognized arguments"):
            parse_config([f"{prefix}=1"])


def test_abbreviation_does_not_lose_to_the_config_file(tmp_path):
    path = tmp_path / "c.json"
    path.write_text(json.dumps({"repo_id": "me/data", "gamma": 0.9}))
    with pytest.raises(SBRError, match="unrecognized arguments: --gam"):
        parse_config(["--config", str(path), "--gam", "0.5"])


def test_every_field_has_help_and_help_exits_zero(cli):
    result = cli(["retrieve", "--help"])
    assert result.rc == 0 and "--config_path" in result.out and "--expert.type" in result.out
    for leaf in LEAVES:
        line = next(line for line in result.out.splitlines() if line.strip().startswith(f"--{leaf.key} "))
        following = result.out.split(line, 1)[1].split("\n  --", 1)[0]
        text = (line.split(maxsplit=2)[2:] or [""])[0] + following
        assert len(" ".join(re.sub(r"\(default:[^)]*\)", "", text).split())) > 10, leaf.key


# ------------------------------------------------------------------------------------------------------
# 3, 12. Staging: a second run on the same output fails at the move; leftovers of killed runs.
# ------------------------------------------------------------------------------------------------------


def test_second_run_on_the_same_output_fails_at_the_move(tmp_path):
    from lerobot_sbr.datasets.staging import staged_output

    out = tmp_path / "out"
    with pytest.raises(SBRError, match="another run wrote it"):
        with staged_output(out, force=False) as stage:
            stage.mkdir()
            (stage / "mine").write_text("second")
            out.mkdir()  # the first run finished meanwhile
            (out / "theirs").write_text("first")
    assert (out / "theirs").read_text() == "first" and leftovers(out) == [out]


@pytest.mark.parametrize("existing", ["folder", "file", None])
@pytest.mark.parametrize("fail", [None, KeyboardInterrupt, SBRError])
def test_staged_output_leaves_target_absent_old_or_new(tmp_path, existing, fail):
    from lerobot_sbr.datasets.staging import staged_output

    out = tmp_path / "out"
    if existing == "folder":
        out.mkdir()
        (out / "old").write_text("old")
    elif existing == "file":
        out.write_text("old file")
    before = tree_hashes(tmp_path)
    try:
        with staged_output(out, force=True) as stage:
            stage.mkdir()
            (stage / "new").write_text("new")
            if fail:
                raise fail("boom")
    except (KeyboardInterrupt, SBRError):
        pass
    if fail:
        assert tree_hashes(tmp_path) == before
    else:
        assert (out / "new").read_text() == "new"
    assert leftovers(out) == ([out] if fail is None or existing else [])


def test_leftovers_of_killed_runs_are_cleaned_and_old_output_restored(tmp_path):
    from lerobot_sbr.datasets.feature_cache import FeatureCache
    from lerobot_sbr.datasets.staging import recover_leftovers

    out, pid = tmp_path / "out", dead_pid()
    partial = tmp_path / f".out.partial-{pid}"
    partial.mkdir()
    (partial / "half").write_text("x")
    old = tmp_path / f".out.old-{pid}"
    old.mkdir()
    (old / "complete").write_text("previous output")
    mine = tmp_path / f".out.partial-{os.getpid()}"  # this process's: not stale
    mine.mkdir()
    recover_leftovers(out)
    assert not partial.exists() and not old.exists() and mine.exists()
    assert (out / "complete").read_text() == "previous output"
    cache = tmp_path / "cache"
    cache.mkdir()
    (cache / f"abc.npy.tmp-{pid}").write_bytes(b"half")
    (cache / "abc.npy").write_bytes(b"whole")
    FeatureCache(cache)
    assert sorted(p.name for p in cache.iterdir()) == ["abc.npy"]


def test_force_over_a_regular_file_leaves_nothing(tmp_path):
    from lerobot_sbr.datasets.staging import staged_output

    out = tmp_path / "out"
    out.write_text("a file")
    with staged_output(out, force=True) as stage:
        stage.mkdir()
    assert out.is_dir() and sorted(p.name for p in tmp_path.iterdir()) == ["out"]


# ------------------------------------------------------------------------------------------------------
# 4-6, 8. Options checked before any work.
# ------------------------------------------------------------------------------------------------------

OPTION_CASES = {
    "expert root is the source": (lambda s: ["--expert-repo-id", "x/y", "--expert-root", s.root], ["itself"]),
    "success key not boolean": (
        lambda s: ["--expert-success-key", "observation.state"],
        ["boolean", "next.success"],
    ),
    "scratch size": (
        lambda s: [*EXPERTS, "--image-features", "scratch", "--scratch-size", "4096"],
        ["--camera_features.size", str(SCRATCH_SIZE_MAX), "4096"],
    ),
    "lr nan": (lambda s: [*EXPERTS, "--wm-lr", "nan"], ["--encoder.lr", "finite"]),
    "lr negative": (lambda s: [*EXPERTS, "--wm-lr", "-1"], ["--encoder.lr", "> 0"]),
    "delta inf": (lambda s: [*EXPERTS, "--delta", "inf"], ["--search.delta"]),
    "delta inf (new spelling)": (lambda s: [*EXPERTS, "--search.delta=inf"], ["--search.delta"]),
    "removed flag": (lambda s: [*EXPERTS, "--max-retrieved-share", "0.5"], ["removed", "results/README.md"]),
    "removed flag (expert copies)": (
        lambda s: [*EXPERTS, "--min-expert-frame-share", "0.5"],
        ["--min-expert-frame-share was removed", "results/README.md"],
    ),
    "draccus type error": (lambda s: [*EXPERTS, "--search.k=ten"], ["search.k", "ten"]),
    "draccus unknown key": (lambda s: [*EXPERTS, "--search.bogus=1"], ["unrecognized", "--search.bogus"]),
    "draccus bad choice": (lambda s: [*EXPERTS, "--encoder.type=vae"], ["--encoder.type", "vae"]),
    "seed huge": (lambda s: [*EXPERTS, "--seed", str(2**70)], ["--seed", "32-bit"]),
    "device bogus": (lambda s: [*EXPERTS, "--device", "bogus"], ["--device bogus", "cpu"]),
}


@pytest.mark.parametrize("case", list(OPTION_CASES))
def test_bad_options_fail_before_any_work(cli, fast_args, toy_plain, tmp_path, case):
    make_args, words = OPTION_CASES[case]
    args = make_args(toy_plain)
    out = tmp_path / "out"
    assert_one_message(retrieve(cli, fast_args, toy_plain, out, *args), *words)
    assert leftovers(out) == [] and tree_hashes(toy_plain.root) == toy_plain.hashes


def test_cache_dir_that_is_a_file(tmp_path):
    from lerobot_sbr.datasets.feature_cache import FeatureCache

    path = tmp_path / "file"
    path.write_text("x")
    with pytest.raises(SBRError, match="is a file"):
        FeatureCache(path)


def test_expert_episode_range_is_clipped_before_expanding():
    from lerobot_sbr.datasets.expert_episodes import parse_episode_list

    assert parse_episode_list("0-1000000000", set(range(10))) == [*range(10), 1000000000]


UNWRITABLE = {
    "under /proc": lambda tmp: Path("/proc/lerobot_sbr_out"),
    "name too long": lambda tmp: tmp / ("x" * 300),
    "parent is a file": lambda tmp: tmp / "file" / "out",
}


@pytest.mark.parametrize("case", list(UNWRITABLE))
def test_unwritable_output_fails_before_any_work(cli, fast_args, toy_plain, tmp_path, case, monkeypatch):
    (tmp_path / "file").write_text("x")
    out = UNWRITABLE[case](tmp_path)
    import lerobot_sbr.retrieve.pipeline as pipeline

    monkeypatch.setattr(pipeline, "handle_load", lambda *a: pytest.fail("loaded before the output check"))
    assert_one_message(retrieve(cli, fast_args, toy_plain, out, *EXPERTS), "cannot create the output folder")


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores permissions")
def test_read_only_output_folder(cli, fast_args, toy_plain, tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o500)
    try:
        result = retrieve(cli, fast_args, toy_plain, folder / "out", *EXPERTS)
    finally:
        folder.chmod(0o700)
    assert_one_message(result, "cannot create the output folder", "permission")


# ------------------------------------------------------------------------------------------------------
# 7, 9, 10, 8 (task index). Corrupted copies of a real dataset: each names the file and the fix.
# ------------------------------------------------------------------------------------------------------


def _episodes_file(root: Path) -> Path:
    return next(iter(sorted((root / "meta" / "episodes").rglob("*.parquet"))))


def _data_file(root: Path) -> Path:
    return next(iter(sorted((root / "data").rglob("*.parquet"))))


def _edit_parquet(path: Path, edit) -> None:
    pq.write_table(edit(pq.read_table(path)), path)


def _set_column(table: pa.Table, name: str, values) -> pa.Table:
    return table.set_column(table.column_names.index(name), name, pa.array(values))


def _episode_length(root: Path) -> str:
    def edit(t):
        lengths = t.column("length").to_pylist()
        lengths[2] = lengths[2] // 2
        return _set_column(t, "length", lengths)

    _edit_parquet(_episodes_file(root), edit)
    return "episode 2 has length 15"


def _episode_offset(root: Path) -> str:
    def edit(t):
        starts = t.column("dataset_from_index").to_pylist()
        starts[3] += 1
        return _set_column(t, "dataset_from_index", starts)

    _edit_parquet(_episodes_file(root), edit)
    return "dataset_from_index"


def _unlisted_episode(root: Path) -> str:
    def edit(t):
        episodes = t.column("episode_index").to_pylist()
        return _set_column(t, "episode_index", [99 if e == 9 else e for e in episodes])

    _edit_parquet(_data_file(root), edit)
    return "99"


def _unknown_task(root: Path) -> str:
    def edit(t):
        return _set_column(t, "task_index", [7] * t.num_rows)

    _edit_parquet(_data_file(root), edit)
    return "task_index [7]"


def _string_column(root: Path) -> str:
    def edit(t):
        return _set_column(t, "action", [str(v) for v in t.column("action").to_pylist()])

    _edit_parquet(_data_file(root), edit)
    return "'action'"


def _wrong_width(root: Path) -> str:
    def edit(t):
        return _set_column(t, "action", [v[:2] for v in t.column("action").to_pylist()])

    _edit_parquet(_data_file(root), edit)
    return "'action'"


def _json_edit(name: str, key: str, value):
    def corrupt(root: Path) -> str:
        path = root / "meta" / name
        info = json.loads(path.read_text())
        info[key] = value
        path.write_text(json.dumps(info))
        return key

    return corrupt


def _truncate(relative: str):
    def corrupt(root: Path) -> str:
        path = root / relative
        path.write_text(path.read_text()[:40])
        return relative

    return corrupt


def _remove(pick):
    def corrupt(root: Path) -> str:
        path = pick(root)
        path.unlink() if path.is_file() else __import__("shutil").rmtree(path)
        return str(path.relative_to(root))

    return corrupt


CORRUPTIONS = {
    "episode length": _episode_length,
    "episode offset": _episode_offset,
    "episode not in the metadata": _unlisted_episode,
    "task index without task": _unknown_task,
    "string column": _string_column,
    "wrong width": _wrong_width,
    "fps ten": _json_edit("info.json", "fps", "ten"),
    "corrupt stats.json": _truncate("meta/stats.json"),
    "no meta/episodes": _remove(lambda r: r / "meta" / "episodes"),
    "no episodes file": lambda root: _remove(_episodes_file)(root) and "meta/episodes",
    "no data": _remove(lambda r: r / "data"),
    "no data file": _remove(_data_file),
    "no tasks.parquet": _remove(lambda r: r / "meta" / "tasks.parquet"),
}


@pytest.mark.parametrize("case", list(CORRUPTIONS))
def test_corrupted_dataset_names_the_problem(cli, fast_args, toy_plain, copy_dataset, tmp_path, case):
    source = copy_dataset(toy_plain)
    word = CORRUPTIONS[case](source.root)
    source.hashes = tree_hashes(source.root)
    out = tmp_path / "out"
    result = retrieve(cli, fast_args, source, out, *EXPERTS)
    assert_one_message(result, word)
    assert "offline" not in result.err.lower()
    assert leftovers(out) == [] and tree_hashes(source.root) == source.hashes


def test_missing_video_file_is_named(cli, fast_args, toy_video, copy_dataset, tmp_path):
    source = copy_dataset(toy_video)
    video = next(iter(sorted((source.root / "videos").rglob("*.mp4"))))
    video.unlink()
    result = retrieve(cli, fast_args, source, tmp_path / "out", *EXPERTS, "--image-features", "scratch")
    assert_one_message(result, str(video.relative_to(source.root)), "missing")
    assert "offline" not in result.err.lower()


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores permissions")
def test_unreadable_info_json_is_a_permission_problem(cli, fast_args, toy_plain, copy_dataset, tmp_path):
    source = copy_dataset(toy_plain)
    info = source.root / "meta" / "info.json"
    info.chmod(0)
    try:
        result = retrieve(cli, fast_args, source, tmp_path / "out", *EXPERTS)
    finally:
        info.chmod(0o644)
    assert_one_message(result, "permission")
    assert "corrupt" not in result.err


def test_nan_in_the_expert_dataset_names_the_dataset(
    cli, fast_args, toy_plain, experts_plain, copy_dataset, tmp_path
):
    experts = copy_dataset(experts_plain)

    def edit(t):
        rows = t.column("observation.state").to_pylist()
        rows[31][0] = float("nan")
        return _set_column(t, "observation.state", rows)

    _edit_parquet(_data_file(experts.root), edit)
    args = ["--expert-repo-id", experts.repo_id, "--expert-root", experts.root]
    result = retrieve(cli, fast_args, toy_plain, tmp_path / "out", *args)
    assert_one_message(result, "NaN", experts.repo_id, "episode(s) [1]")


# ------------------------------------------------------------------------------------------------------
# 11. Ctrl-C and SIGTERM: one line, exit 130, staging removed.
# ------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("how", ["sigint", "sigterm"])
def test_interrupt_prints_one_line_and_cleans_up(cli, fast_args, toy_plain, tmp_path, monkeypatch, how):
    import lerobot_sbr.retrieve.pipeline as pipeline
    from lerobot_sbr.datasets.staging import staged_output

    def interrupted_write(target, *args, **kwargs):
        with staged_output(target[1], False) as stage:
            stage.mkdir()
            (stage / "half").write_text("x")
            if how == "sigint":
                raise KeyboardInterrupt
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)

    monkeypatch.setattr(pipeline, "handle_write", interrupted_write)
    out = tmp_path / "out"
    result = retrieve(cli, fast_args, toy_plain, out, *EXPERTS, "--delta", "0.9")
    assert result.rc == (130 if how == "sigint" else 143), result.err
    assert result.err.strip().splitlines()[-1].endswith("; nothing written.")
    assert "Traceback" not in result.err and leftovers(out) == []


# ------------------------------------------------------------------------------------------------------
# 8. inspect and --push-to-hub.
# ------------------------------------------------------------------------------------------------------


@settings(max_examples=60, deadline=None, suppress_health_check=FUNCTION_SCOPED)
@given(flips=st.lists(st.floats(0, 1, exclude_max=True), min_size=1, max_size=30))
def test_flipped_bytes_in_the_frames_npz(main_run, tmp_path, flips):
    from lerobot_sbr.constants import ARRAYS_NAME
    from lerobot_sbr.datasets.retrieval_output import RetrievalArrays

    data = bytearray((main_run.output_root / ARRAYS_NAME).read_bytes())
    for f in flips:
        data[int(f * len(data))] ^= 0xFF
    (tmp_path / ARRAYS_NAME).write_bytes(bytes(data))
    try:
        RetrievalArrays.load(tmp_path)  # a flip in padding or a name can leave the arrays readable
    except SBRError as e:
        assert "damaged" in str(e) or "inconsistent" in str(e) or "lacks" in str(e)


def test_inspect_save_onto_a_folder(cli, tmp_path):
    result = cli(["inspect", str(tmp_path), "--save", str(tmp_path)])
    assert_one_message(result, "is a folder", command="inspect")


def test_push_offline_keeps_the_summary_and_passes_private_and_branch(
    cli, fast_args, toy_plain, tmp_path, monkeypatch
):
    from huggingface_hub.errors import OfflineModeIsEnabled
    from lerobot.datasets import LeRobotDataset

    calls = []

    def offline(self, **kwargs):
        calls.append(kwargs)
        raise OfflineModeIsEnabled("Cannot reach the hub: offline mode is enabled.")

    monkeypatch.setattr(LeRobotDataset, "push_to_hub", offline)
    out = tmp_path / "out"
    result = retrieve(
        cli,
        fast_args,
        toy_plain,
        out,
        *EXPERTS,
        "--delta",
        "0.9",
        "--push-to-hub",
        "--private",
        "--branch",
        "v1",
    )
    assert_one_message(result, "--push-to-hub", "unset HF_HUB_OFFLINE", "written locally")
    assert "Wrote" in result.out and (out / "sbr_report.json").exists()
    assert calls[0]["private"] is True and calls[0]["branch"] == "v1"


# ------------------------------------------------------------------------------------------------------
# 13. No entries left under the `datasets` cache.
# ------------------------------------------------------------------------------------------------------


def test_runs_leave_nothing_in_the_datasets_cache(
    cli, fast_args, toy_plain, copy_dataset, tmp_path, monkeypatch
):
    import datasets.config

    source = copy_dataset(toy_plain)  # files the cache has never seen: without the fix, a new entry
    # This test's own cache folder: other processes (a second test run) write to the shared one.
    cache = tmp_path / "datasets_cache"
    monkeypatch.setattr(datasets.config, "HF_DATASETS_CACHE", cache)
    result = retrieve(cli, fast_args, source, tmp_path / "out", *EXPERTS, "--delta", "0.9", "--dry-run")
    assert result.rc == 0, result.err
    assert not cache.exists() or not os.listdir(cache)
    assert Path(datasets.config.HF_DATASETS_CACHE) == cache


# 1, 2, 8 (generated): any value either parses into a valid config or is one SBRError; --config < flags.
# ------------------------------------------------------------------------------------------------------

_NUMBER_TEXT = st.one_of(
    st.integers(-(2**80), 2**80).map(str),
    st.floats().map(repr),
    st.sampled_from(["nan", "-inf", "1e400", "0", "-0.0", "1_0", "0x10", ""]),
)
NUMBER_LEAVES = [leaf for leaf in LEAVES if _item(leaf.type)[0] in (int, float)]
OLD_NUMBER_FLAGS = [n for n, a in ALIASES.items() if a.kind == "value" and n not in ("repo_id", "root")]


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_any_value_is_valid_or_one_clean_error(data):
    text = data.draw(_NUMBER_TEXT)
    if data.draw(st.booleans()):
        leaf = data.draw(st.sampled_from(NUMBER_LEAVES))
        types_ = [f"--{where}.type={name}" for where, name in leaf.choices if where != "expert"]
        argv = [*types_, f"--{leaf.key}={text}"]
    else:
        argv = ["--" + data.draw(st.sampled_from(OLD_NUMBER_FLAGS)).replace("_", "-"), text]
    try:
        config = parse_config(["--repo-id", "me/data", "--expert-episodes", "0", *argv])
        config.validate()
    except SBRError as e:
        assert str(e) and "\n" not in str(e)


# The same value through each spelling: old dashes, old snake case, the dotted key.
_PRECEDENCE = {
    "k": (st.integers(1, 50), "search.k", lambda c: c.search.k),
    "wm_steps": (st.integers(1, 99), "encoder.steps", lambda c: c.encoder.steps),
    "gamma": (st.floats(0.1, 1.0), "search.gamma", lambda c: c.search.gamma),
}


@settings(max_examples=100, deadline=None, suppress_health_check=FUNCTION_SCOPED)
@given(
    config=st.fixed_dictionaries({}, optional={k: v[0] for k, v in _PRECEDENCE.items()}),
    flags=st.fixed_dictionaries({}, optional={k: v[0] for k, v in _PRECEDENCE.items()}),
    spelling=st.sampled_from(["dash", "snake", "dotted"]),
    nested=st.booleans(),
)
def test_flags_win_over_config_in_any_spelling(tmp_path, config, flags, spelling, nested):
    from lerobot_sbr.retrieve.legacy import translate_mapping

    path = tmp_path / "c.json"
    values = {"repo_id": "me/data", **config}
    path.write_text(json.dumps(translate_mapping(values, "test") if nested else values))
    argv = ["--config", str(path)]
    for key, value in flags.items():
        if spelling == "dotted":
            argv.append(f"--{_PRECEDENCE[key][1]}={value}")
        else:
            argv += ["--" + (key if spelling == "snake" else key.replace("_", "-")), str(value)]
    opts = parse_config(argv)
    defaults = RetrieveConfig()
    for key, (_, _, get) in _PRECEDENCE.items():
        expected = flags.get(key, config.get(key, get(defaults)))
        assert get(opts) == pytest.approx(expected), key


def test_log_lines_name_the_final_path(tmp_path, caplog):
    import logging

    from lerobot_sbr.datasets.staging import staged_output

    out = tmp_path / "out"
    with caplog.at_level(logging.INFO), staged_output(out, force=False) as stage:
        stage.mkdir()
        logging.getLogger("lerobot").warning("wrote %s", stage / "meta" / "info.json")
    assert str(out / "meta" / "info.json") in caplog.text and ".partial-" not in caplog.text
