"""Checking that another dataset (an expert dataset, a prior) matches the main one, with explicit renames.

Every source of a retrieval run must share fps and the feature layout: the same features with the same dtype,
shape and per-dimension *names* (``features_equal_for_merge`` compares names as well as shapes). Where a
dataset only names things differently, the user says how they correspond:

- ``--camera-map other_key=main_key``: a camera recorded under another key (``observation.images.wrist`` for
  ``observation.images.hand``). The source's frames are read, cached and written under its own key.
- ``--joint-map other_name=main_name``: a state/action dimension named differently (``shoulder_pan`` for
  ``joint_1``). Only the name changes; the dimensions must already be in the main dataset's order.
"""

from __future__ import annotations

import copy

from lerobot_sbr.datasets.camera_frames import camera_key
from lerobot_sbr.datasets.reading import DEFAULT_KEYS, IMAGE_PREFIX
from lerobot_sbr.errors import SBRError


def parse_name_map(
    pairs: list[str] | None, flag: str, form: str = "OTHER=MAIN", example: str = "wrist=hand"
) -> dict[str, str]:
    """``["a=b", "c=d"]`` as ``{"a": "b", "c": "d"}`` (other dataset's name -> main dataset's name).

    Raises:
        SBRError: A pair without exactly one ``=``, an empty side, or a name mapped twice.
    """
    mapping: dict[str, str] = {}
    for pair in pairs or []:
        parts = pair.split("=")
        if len(parts) != 2 or not parts[0].strip() or not parts[1].strip():
            raise SBRError(f"{flag} takes {form} pairs, e.g. {flag} {example}; got {pair!r}.")
        other, main = parts[0].strip(), parts[1].strip()
        if other in mapping and mapping[other] != main:
            raise SBRError(f"{flag} maps {other!r} twice ({mapping[other]!r} and {main!r}); keep one.")
        mapping[other] = main
    return mapping


def _user_features(features: dict) -> dict:
    """The features of a dataset other than the columns every LeRobotDataset has."""
    return {k: v for k, v in features.items() if k not in DEFAULT_KEYS}


def _differing_fields(a: dict, b: dict) -> str:
    """The fields in which two entries of one feature differ, comma-separated (e.g. ``shape, names``)."""
    return ", ".join(f for f in sorted(set(a) | set(b)) if a.get(f) != b.get(f))


def _rename_names(names, joint_map: dict[str, str]):
    """A feature's ``names`` (a list, or LeRobot's ``{"motors": [...]}``) with ``joint_map`` applied."""
    if isinstance(names, list):
        return [joint_map.get(n, n) if isinstance(n, str) else n for n in names]
    if isinstance(names, dict):
        return {k: _rename_names(v, joint_map) for k, v in names.items()}
    return names


def mapped_features(features: dict, camera_map: dict[str, str], joint_map: dict[str, str]) -> dict:
    """``features`` as the main dataset would call them: cameras renamed by ``camera_map`` (keys in either
    spelling), state/action dimension names by ``joint_map``."""
    cameras = {camera_key(k): camera_key(v) for k, v in camera_map.items()}
    out = {}
    for key, ft in features.items():
        ft = copy.deepcopy(ft)
        if ft.get("dtype") not in ("video", "image") and "names" in ft:
            ft["names"] = _rename_names(ft["names"], joint_map)
        out[cameras.get(key, key)] = ft
    return out


def output_key_map(dataset, camera_map: dict[str, str]) -> dict[str, str]:
    """The main dataset's key of each renamed camera of ``dataset`` -> its key in ``dataset``."""
    present = set(dataset.meta.features)
    return {camera_key(v): camera_key(k) for k, v in camera_map.items() if camera_key(k) in present}


def check_same_features(
    main,
    other,
    what: str = "expert dataset",
    camera_map: dict[str, str] | None = None,
    joint_map: dict[str, str] | None = None,
) -> None:
    """Raises :class:`SBRError` when ``other``'s features or fps differ from the main dataset's.

    The features, after ``camera_map``/``joint_map``, must be equal as LeRobot's ``features_equal_for_merge``
    sees them (dtype, shape, names and video info, video-encoder settings aside), the columns every dataset
    has left out.

    Args:
        main: The main LeRobotDataset.
        other: The dataset to check.
        what: How the message calls ``other`` (``expert dataset``, ``prior dataset p1``).
        camera_map: ``other_key -> main_key`` camera renames.
        joint_map: ``other_name -> main_name`` state/action dimension renames.
    """
    from lerobot.datasets.feature_utils import features_equal_for_merge

    a = _user_features(main.meta.features)
    b = mapped_features(_user_features(other.meta.features), camera_map or {}, joint_map or {})
    name = f"The {what} ({other.repo_id} at {other.root})"
    if not features_equal_for_merge(a, b):
        only_main, only_other = sorted(set(a) - set(b)), sorted(set(b) - set(a))
        differ = [
            f"{k} ({_differing_fields(a[k], b[k])})"
            for k in sorted(set(a) & set(b))
            if not features_equal_for_merge({k: a[k]}, {k: b[k]})
        ]
        hint = _hint(only_main, only_other, differ)
        raise SBRError(
            f"{name} does not match the main dataset's features: only in main {only_main}, only in the "
            f"{what} {only_other}, different {differ}. {hint}"
        )
    if main.meta.fps != other.meta.fps:
        raise SBRError(
            f"{name} runs at {other.meta.fps} fps and the main one at {main.meta.fps} fps; resample one of "
            "them so both have the same fps."
        )


def _hint(only_main: list[str], only_other: list[str], differ: list[str]) -> str:
    """What to do about a mismatch: a rename flag when one fits, else record with the same robot."""
    if any(k.startswith(IMAGE_PREFIX) for k in only_main) and any(
        k.startswith(IMAGE_PREFIX) for k in only_other
    ):
        return "If a camera is only named differently, map it with --camera-map OTHER=MAIN."
    if any("names" in d for d in differ):
        return (
            "If joints are only named differently (same order), map them with --joint-map OTHER=MAIN; "
            "dimensions in another order need the dataset re-recorded or converted."
        )
    return "All datasets of a run must be recorded with the same robot and cameras."
