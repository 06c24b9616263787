"""`accelerate launch -m lerobot_sbr retrieve` with 2 CPU processes (gloo) against a plain run."""

import json
import os
import subprocess

import numpy as np
import pytest
from conftest import FAST_ARGS, MAIN_RUN_ARGS, VENV_BIN, output_frames

from lerobot_sbr.constants import ARRAYS_NAME, REPORT_NAME

ACCELERATE_2_CPU = [
    str(VENV_BIN / "accelerate"),
    "launch",
    "--multi_gpu",  # accelerate's torchrun launcher; each process then picks gloo, as --device is cpu
    "--num_processes",
    "2",
    "--num_machines",
    "1",
    "--mixed_precision",
    "no",
    "--dynamo_backend",
    "no",
    "-m",
    "lerobot_sbr",
]


def _retrieve(launcher: list[str], toy, out, cache) -> subprocess.CompletedProcess:
    args = [*toy.args(), *MAIN_RUN_ARGS, *FAST_ARGS, "--image-features", "scratch", "--cache-dir", str(cache)]
    env = os.environ | {"OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1"}
    cmd = [*launcher, "retrieve", *args, "--device", "cpu", "--output-root", str(out)]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)


def _cache_arrays(cache) -> dict[str, np.ndarray]:
    return {p.name: np.load(p) for p in sorted(cache.glob("*.npy"))}


@pytest.mark.slow
def test_two_processes_give_the_single_process_output(toy_video, tmp_path):
    single = _retrieve([str(VENV_BIN / "lerobot-sbr")], toy_video, tmp_path / "one", tmp_path / "cache1")
    assert single.returncode == 0, single.stderr
    launched = _retrieve(ACCELERATE_2_CPU, toy_video, tmp_path / "two", tmp_path / "cache2")
    assert launched.returncode == 0, launched.stderr[-3000:]

    one, two = _cache_arrays(tmp_path / "cache1"), _cache_arrays(tmp_path / "cache2")
    assert list(one) == list(two) and len(one) == 1  # the whole-camera entry; the shard entries are gone
    for name in one:  # scratch frames: uint8, the same decoded pixels resized by the same code
        np.testing.assert_array_equal(one[name], two[name])

    report = json.loads((tmp_path / "two" / REPORT_NAME).read_text())
    assert report["image_features"]["cache"]["processes"] == 2
    assert report["image_features"]["cache"]["frames"] < len(one[next(iter(one))])  # process 0's share
    a, b = np.load(tmp_path / "one" / ARRAYS_NAME), np.load(tmp_path / "two" / ARRAYS_NAME)
    for key in ("step", "imperfect_rows", "episode_index", "frame_index", "is_expert"):
        np.testing.assert_array_equal(a[key], b[key])
    np.testing.assert_allclose(a["latents"], b["latents"], rtol=1e-5, atol=1e-6)
    data_one, data_two = output_frames(tmp_path / "one"), output_frames(tmp_path / "two")
    assert data_one.columns.tolist() == data_two.columns.tolist()
    for column in ("episode_index", "frame_index", "index", "sbr.step"):
        np.testing.assert_array_equal(data_one[column].to_numpy(), data_two[column].to_numpy())
