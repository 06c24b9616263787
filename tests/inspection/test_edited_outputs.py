"""A retrieval output after LeRobot's dataset tools (``lerobot-edit-dataset``): delete_episodes, split and
merge keep the ``sbr.*`` columns but not the files beside the dataset; `inspect` shows what the columns hold.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_inspect import Rrd

from lerobot_sbr.constants import (
    ARRAYS_NAME,
    REPORT_NAME,
    SOURCE_DATASET_KEY,
    SOURCE_EPISODE_KEY,
    SOURCE_FRAME_KEY,
    STEP_KEY,
)
from lerobot_sbr.constants import WEIGHT_KEY as WEIGHT
from lerobot_sbr.inspection.command import config_from_args
from lerobot_sbr.inspection.output import ALL_SBR_COLUMNS, SBR_COLUMNS, has_sbr_columns
from lerobot_sbr.inspection.recording import run_inspect


def _open(root: Path, repo_id: str = "test/edited"):
    from lerobot.datasets import LeRobotDataset

    return LeRobotDataset(repo_id, root=root)


def _columns(root: Path) -> dict[str, np.ndarray]:
    hf = _open(root).hf_dataset
    values = hf.with_format("numpy", columns=[*SBR_COLUMNS, "episode_index"])[:]
    return {k: np.asarray(v).reshape(len(hf)) for k, v in values.items()}


def _inspect_columns(root: Path, rrd: Path) -> Rrd:
    """Inspects an edited output, checks it is read from its columns, and returns the recording."""
    assert has_sbr_columns(root) and not (root / REPORT_NAME).exists() and not (root / ARRAYS_NAME).exists()
    result = run_inspect(config_from_args([root, "--save", rrd]))
    assert "the output dataset's own" in "\n".join(result.lines())
    cols = _columns(root)
    assert result.frames == len(cols[WEIGHT])
    rec = Rrd(rrd)
    assert not any(e.startswith("/latent_map") or e.startswith("/sbr/similarity") for e in rec.entities)
    report = rec.rows("/report", static=True)[0]
    assert "sbr_frames.npz" in str(report) and "Not shown" in str(report)
    for episode in np.unique(cols["episode_index"]):
        mask = cols["episode_index"] == episode
        kind = "_expert" if (cols[STEP_KEY][mask] == -1).all() else ""
        rows = rec.rows("/sbr/weight", f"out_ep{int(episode):03d}{kind}/frame")
        logged = np.array([r["Scalars:scalars"] for r in rows], dtype=np.float64).reshape(-1)
        np.testing.assert_allclose(logged, cols[WEIGHT][mask], rtol=0, atol=1e-6)
    return rec


@pytest.mark.slow
def test_inspect_after_delete_episodes(main_run, tmp_path):
    from lerobot.datasets.dataset_tools import delete_episodes

    out = tmp_path / "deleted"
    delete_episodes(_open(main_run.output_root), [0, 3], output_dir=out, repo_id="test/deleted")
    rec = _inspect_columns(out, tmp_path / "deleted.rrd")
    assert "/sbr/lanes/frames" in rec.entities and "/camera/top" in rec.entities


@pytest.mark.slow
def test_inspect_after_split(main_run, tmp_path):
    from lerobot.datasets.dataset_tools import split_dataset

    parts = split_dataset(_open(main_run.output_root), {"train": 0.6, "val": 0.4}, output_dir=tmp_path)
    for name, part in parts.items():
        _inspect_columns(Path(part.root), tmp_path / f"{name}.rrd")


def _plain_with_sbr_columns(source_root: Path, out: Path):
    """The documented recipe: give a dataset without the sbr.* columns expert values (weight 1, step -1,
    its own episode and frame indices) so it merges with a retrieval output."""
    from lerobot.datasets.dataset_tools import add_features

    def info(dtype: str) -> dict:
        return {"dtype": dtype, "shape": [1], "names": None}

    return add_features(
        _open(source_root, "test/plain"),
        {
            WEIGHT: (lambda row, ep, frame: np.float32(1.0), info("float32")),
            STEP_KEY: (lambda row, ep, frame: np.int64(-1), info("int64")),
            SOURCE_EPISODE_KEY: (lambda row, ep, frame: np.int64(ep), info("int64")),
            SOURCE_FRAME_KEY: (lambda row, ep, frame: np.int64(frame), info("int64")),
            SOURCE_DATASET_KEY: (lambda row, ep, frame: np.int64(0), info("int64")),
        },
        output_dir=out,
        repo_id="test/plain_sbr",
    )


@pytest.mark.slow
def test_merge_with_a_dataset_without_sbr_columns(main_run, tmp_path):
    from lerobot.datasets.dataset_tools import merge_datasets, remove_feature

    output, plain = _open(main_run.output_root), _open(main_run.source.root, "test/plain")
    with pytest.raises(ValueError, match="Same features"):
        merge_datasets([output, plain], "test/merged_bad", output_dir=tmp_path / "bad")
    # Way 1: the other dataset gets the sbr.* columns as expert frames (weight 1, step -1).
    extended = _plain_with_sbr_columns(main_run.source.root, tmp_path / "plain_sbr")
    merged = merge_datasets([output, extended], "test/merged", output_dir=tmp_path / "merged")
    n_out = len(output.hf_dataset)
    cols = _columns(Path(merged.root))
    assert np.all(cols[WEIGHT][n_out:] == 1.0) and np.all(cols[STEP_KEY][n_out:] == -1)
    _inspect_columns(Path(merged.root), tmp_path / "merged.rrd")
    # Way 2: drop the sbr.* columns of the output (a plain dataset again, no weights).
    stripped = remove_feature(output, list(ALL_SBR_COLUMNS), output_dir=tmp_path / "stripped", repo_id="t/s")
    plain_merge = merge_datasets([stripped, plain], "test/plain_merge", output_dir=tmp_path / "plain_merge")
    assert not has_sbr_columns(plain_merge.root)
    assert plain_merge.meta.total_episodes == output.meta.total_episodes + plain.meta.total_episodes


@pytest.mark.slow
def test_merge_of_two_outputs(main_run, tmp_path):
    from lerobot.datasets.dataset_tools import delete_episodes, merge_datasets

    output = _open(main_run.output_root)
    other = delete_episodes(output, [1], output_dir=tmp_path / "other", repo_id="test/other")
    merged = merge_datasets([output, other], "test/two", output_dir=tmp_path / "two")
    assert merged.meta.total_episodes == 2 * output.meta.total_episodes - 1
    _inspect_columns(Path(merged.root), tmp_path / "two.rrd")
