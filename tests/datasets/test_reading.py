"""Dataset checks of reading.py that need no real dataset: the format version."""

import json
from pathlib import Path

import pytest

from lerobot_sbr.datasets.reading import load_lerobot_dataset
from lerobot_sbr.errors import DatasetFolderError, ParameterError


def test_codebase_version_messages(tmp_path: Path):
    # The I/O layer names the folder and the parameter, never a flag (the command layer words that).
    with pytest.raises(DatasetFolderError, match=r"info.json is missing") as missing:
        load_lerobot_dataset("test/x", tmp_path)
    assert missing.value.parameter == "root" and missing.value.root == tmp_path
    assert "--" not in str(missing.value)
    (tmp_path / "meta").mkdir()
    (tmp_path / "meta" / "info.json").write_text(json.dumps({"codebase_version": "v2.1"}))
    match = r"v2.1; lerobot-sbr reads format v3.0.*convert_dataset_v21_to_v30"
    with pytest.raises(DatasetFolderError, match=match) as old:
        load_lerobot_dataset("test/x", tmp_path)
    assert old.value.use_instead == tmp_path.parent / f"{tmp_path.name}_v3.0"


def test_a_malformed_exclude_list_names_its_parameter(tmp_path: Path):
    with pytest.raises(ParameterError, match="Cannot read episode list 'x'") as bad:
        load_lerobot_dataset("test/x", tmp_path, exclude_episodes="x")
    assert bad.value.parameter == "exclude_episodes" and "--" not in str(bad.value)
