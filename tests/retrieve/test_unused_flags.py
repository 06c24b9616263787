"""Flags that do nothing in the run they were given to warn, naming the flag and why (issue 30); a SIGKILLed
run's private datasets cache is removed by the next run. Generated over every rule of
:data:`lerobot_sbr.retrieve.unused_flags.UNUSED_WHEN`."""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import time

import pytest
from conftest import FAST_ARGS, VENV_BIN
from test_hostile_inputs import EXPERTS, dead_pid

from lerobot_sbr.retrieve.command import parse_config
from lerobot_sbr.retrieve.unused_flags import UNUSED_WHEN, flag_names

BASE = ["--repo-id", "me/data", *EXPERTS]
# Rule -> (old flags that do nothing, the same flags with what makes them work, the same two in the new
# spelling, None where the key has no new spelling).
CASES = {
    "priors.tasks": (
        ["--prior-tasks", "all"],
        ["--prior-tasks", "all", "--prior-repo-id", "lab/play"],
        ["--priors.tasks=[all]"],
        ["--priors.tasks=[all]", "--priors.repo_ids=[lab/play]"],
    ),
    "delta_criterion": (
        ["--delta-criterion", "holdout", "--delta", "0.9"],
        ["--delta-criterion", "holdout", "--delta", "auto"],
        None,
        None,
    ),
    "output.branch": (
        ["--branch", "v1"],
        ["--branch", "v1", "--push-to-hub"],
        ["--output.branch=v1"],
        ["--output.branch=v1", "--output.push_to_hub=true"],
    ),
    "output.private": (
        ["--private"],
        ["--private", "--push-to-hub"],
        ["--output.private=true"],
        ["--output.private=true", "--output.push_to_hub=true"],
    ),
    "dataset.revision": (
        ["--revision", "v2.0", "--root", "/data/x"],
        ["--revision", "v2.0"],
        ["--dataset.revision=v2.0", "--dataset.root=/data/x"],
        ["--dataset.revision=v2.0"],
    ),
    "output.context_before": (
        ["--context-before", "2", "--for-unweighted-policy"],
        ["--context-before", "2"],
        ["--output.context_before=2", "--output.for_unweighted_policy=true"],
        ["--output.context_before=2"],
    ),
    "output.context_after": (
        ["--context-after", "3", "--for-unweighted-policy"],
        ["--context-after", "3"],
        ["--output.context_after=3", "--output.for_unweighted_policy=true"],
        ["--output.context_after=3"],
    ),
}


def _warnings(caplog, argv: list[str]) -> list[str]:
    from lerobot_sbr.retrieve.command import config_from_args

    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="lerobot_sbr"):
        config_from_args([str(a) for a in argv])
    return [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]


def test_every_rule_has_a_case():
    assert set(CASES) == set(UNUSED_WHEN)


@pytest.mark.parametrize("key", list(UNUSED_WHEN))
def test_a_flag_that_does_nothing_warns_once_naming_it(caplog, tmp_path, key):
    unused, used, new_unused, new_used = CASES[key]
    flag = flag_names(key)
    found = _warnings(caplog, [*BASE, *unused])
    assert len(found) == 1 and found[0].startswith(f"{flag} does nothing here: "), found
    assert unused[0] in found[0]  # the old spelling given is named
    assert _warnings(caplog, [*BASE, *used]) == []
    if new_unused is not None:  # the new spelling warns the same
        assert _warnings(caplog, [*BASE, *new_unused]) == found
        assert new_unused[0].split("=")[0] in found[0]
        assert _warnings(caplog, [*BASE, *new_used]) == []
    # Given in --config it is as much given as on the command line: an old flat file and a nested one.
    flat = tmp_path / "flat.json"
    values = {}
    i = 0
    while i < len(unused):
        name = unused[i][2:].replace("-", "_")
        if i + 1 < len(unused) and not unused[i + 1].startswith("--"):
            values[name], i = unused[i + 1], i + 2
        else:
            values[name], i = True, i + 1
    for name, value in values.items():
        if isinstance(value, str) and value.replace(".", "", 1).isdigit():
            values[name] = float(value) if "." in value else int(value)
    for name in ("prior_tasks", "camera_map", "joint_map"):
        if name in values:
            values[name] = [values[name]]
    flat.write_text(json.dumps(values))
    found = _warnings(caplog, [*BASE, "--config", flat])
    assert len(found) == 1 and found[0].startswith(f"{flag} does nothing here: "), found
    if key != "delta_criterion":
        nested = tmp_path / "nested.json"
        group, name = key.split(".")
        nested.write_text(json.dumps({group: {name: _config(parse_config(new_unused + BASE), key)}}))
        found = _warnings(caplog, [*BASE, *new_unused[1:], "--config_path", nested])
        assert len(found) == 1 and found[0].startswith(f"{flag} does nothing here: "), found


def _config(config, key: str):
    group, name = key.split(".")
    return getattr(getattr(config, group), name)


def test_defaults_never_warn(caplog):
    assert _warnings(caplog, BASE) == []
    assert (
        _warnings(caplog, ["--dataset.repo_id=me/data", "--expert.type=episodes", "--expert.episodes=0-2"])
        == []
    )


def test_the_warning_says_why(caplog):
    (message,) = _warnings(caplog, [*BASE, "--delta-criterion", "holdout", "--delta", "0.9"])
    assert "--delta auto" in message and "0.9" in message
    (message,) = _warnings(caplog, [*BASE, "--revision", "v2.0", "--root", "/data/x"])
    assert "/data/x" in message and "drop --dataset.root" in message


def test_a_key_of_another_choice_is_an_error_not_a_warning(cli):
    """The old --ilid-threshold without --method ilid warned; in the tree the threshold is a key of
    --method.type=ilid only, so draccus refuses it (exit 2, one line)."""
    result = cli(["retrieve", *BASE, "--ilid-threshold", "0.3"])
    assert result.rc == 2 and "threshold" in result.err and "Traceback" not in result.err


# ------------------------------------------------------------------------------------------------------
# The private datasets cache of a killed run.
# ------------------------------------------------------------------------------------------------------


def test_stale_cache_folders_of_dead_runs_are_removed(tmp_path, monkeypatch):
    import tempfile

    from lerobot_sbr.datasets.private_cache import PREFIX, make_private_cache_dir

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    dead = tmp_path / f"{PREFIX}{dead_pid()}-abc"
    (dead / "sub").mkdir(parents=True)
    (dead / "sub" / "cache.arrow").write_bytes(b"x")
    alive = tmp_path / f"{PREFIX}{os.getppid()}-def"  # a running process's: kept
    alive.mkdir()
    other = tmp_path / f"{PREFIX}notapid"  # not ours: kept
    other.mkdir()
    mine = make_private_cache_dir()
    assert mine.parent == tmp_path and mine.name.startswith(f"{PREFIX}{os.getpid()}-")
    assert not dead.exists() and alive.exists() and other.exists()


def test_a_sigkilled_runs_cache_is_removed_by_the_next_run(toy_plain, tmp_path):
    from lerobot_sbr.datasets.private_cache import PREFIX

    env = {**os.environ, "TMPDIR": str(tmp_path), "PYTHONPATH": os.pathsep.join(sys.path)}
    args = ["retrieve", *toy_plain.args(), *EXPERTS, *FAST_ARGS, "--dry-run", "--delta", "0.9"]
    proc = subprocess.Popen([VENV_BIN / "lerobot-sbr", *args], env=env, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while not list(tmp_path.glob(f"{PREFIX}{proc.pid}-*")) and time.monotonic() < deadline:
        assert proc.poll() is None, "the run ended before its cache folder appeared"
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    (left,) = tmp_path.glob(f"{PREFIX}{proc.pid}-*")
    later = subprocess.run(
        [VENV_BIN / "lerobot-sbr", "inspect", tmp_path / "nothing"], env=env, capture_output=True, text=True
    )
    assert later.returncode == 2, later.stderr
    assert not left.exists() and not list(tmp_path.glob(f"{PREFIX}*"))
