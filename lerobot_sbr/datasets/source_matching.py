"""Feature names: every dataset's renamed into the output's, and another dataset (an expert dataset, a prior)
checked to match the main one.

Every source of a retrieval run must share fps and the feature layout: the same features with the same dtype,
shape and per-dimension *names* (``features_equal_for_merge`` compares names as well as shapes). Where a
dataset only names things differently, the user says how they correspond, once for every dataset read (the
main one included; a rename applies to each dataset that has the name):

- a feature map ``name=output_name`` (:func:`feature_renames`): a feature under another key, e.g.
  ``observation.joint_positions=observation.state``, ``actions=action`` or
  ``observation.images.head_cam=observation.images.cam_high``. The output holds it under the output name;
  its values and video files are read from the dataset's own key.
- a camera map ``name=output_name`` (cameras in either spelling, ``wrist=hand``): the same for cameras.
- a joint map ``name=output_name``: a state/action dimension named differently (``shoulder_pan`` for
  ``joint_1``). Only the name changes; the dimensions must already be in the main dataset's order.
"""

from __future__ import annotations

import copy

from lerobot_sbr.datasets.camera_frames import camera_key
from lerobot_sbr.datasets.reading import DEFAULT_KEYS, IMAGE_PREFIX
from lerobot_sbr.errors import FeatureMismatchError, SBRError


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


def feature_renames(feature_map: dict[str, str], camera_map: dict[str, str]) -> dict[str, str]:
    """The dataset key -> output key renames of a feature map (full keys) and a camera map (camera names in
    either spelling), as one mapping.

    Raises:
        SBRError: A key renamed two ways, or two keys renamed to one name.
    """
    renames = dict(feature_map)
    for name, output in camera_map.items():
        key, target = camera_key(name), camera_key(output)
        if renames.get(key, target) != target:
            raise SBRError(
                f"{key} is renamed to both {renames[key]} (feature map) and {target} (camera map); keep one."
            )
        renames[key] = target
    return renames


def renamed_keys(features: dict, renames: dict[str, str], what: str) -> dict[str, str]:
    """The output key -> dataset key of each feature of ``features`` that ``renames`` renames.

    Args:
        features: The dataset's features (``meta.features``).
        renames: Dataset key -> output key (:func:`feature_renames`); keys the dataset lacks are skipped.
        what: How messages call the dataset (``source dataset``, ``prior dataset p1``).

    Raises:
        SBRError: Two features would end up under one name (two renamed to it, or one renamed onto a
            feature the dataset keeps), or a rename touches a column every dataset has.
    """
    key_map = {}
    for own, output in renames.items():
        if own not in features or own == output:
            continue
        if own in DEFAULT_KEYS or output in DEFAULT_KEYS:
            raise SBRError(f"The {what}: {own}={output} renames a column every LeRobotDataset has; drop it.")
        if output in key_map:
            raise SBRError(
                f"The {what}: {key_map[output]} and {own} are both renamed to {output}; keep one of the two."
            )
        if output in features and output not in renames:
            raise SBRError(
                f"The {what} has both {own} and {output}, and {own} is renamed to {output}; rename "
                f"{output} too (e.g. {output}=observation.{output.split('.')[-1]}_unused) or drop the rename."
            )
        key_map[output] = own
    return key_map


def output_names(features: dict, key_map: dict[str, str], joint_map: dict[str, str]) -> dict:
    """A dataset's user features as the output names them: keys through ``key_map`` (output -> own),
    state/action dimension names through ``joint_map``."""
    own_to_output = {own: output for output, own in key_map.items()}
    renamed = {own_to_output.get(k, k): ft for k, ft in _user_features(features).items()}
    return mapped_features(renamed, {}, joint_map)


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


def check_same_features(
    main,
    other,
    what: str = "expert dataset",
    camera_map: dict[str, str] | None = None,
    joint_map: dict[str, str] | None = None,
    main_features: dict | None = None,
    key_map: dict[str, str] | None = None,
) -> None:
    """Raises :class:`SBRError` when ``other``'s features or fps differ from the main dataset's
    (:class:`FeatureMismatchError` for the features).

    The features, after ``camera_map``/``joint_map``, must be equal as LeRobot's ``features_equal_for_merge``
    sees them (dtype, shape, names and video info, video-encoder settings aside), the columns every dataset
    has left out.

    Args:
        main: The main LeRobotDataset.
        other: The dataset to check.
        what: How the message calls ``other`` (``expert dataset``, ``prior dataset p1``).
        camera_map: ``other_key -> main_key`` camera renames (either spelling).
        joint_map: ``other_name -> main_name`` state/action dimension renames.
        main_features: The main dataset's user features under the output's names (:func:`output_names`);
            default: its own.
        key_map: ``output_key -> other_key`` feature renames of ``other`` (:func:`renamed_keys`).
    """
    from lerobot.datasets.feature_utils import features_equal_for_merge

    a = main_features if main_features is not None else _user_features(main.meta.features)
    b = mapped_features(
        output_names(other.meta.features, key_map or {}, {}), camera_map or {}, joint_map or {}
    )
    name = f"The {what} ({other.repo_id} at {other.root})"
    if not features_equal_for_merge(a, b):
        only_main, only_other = sorted(set(a) - set(b)), sorted(set(b) - set(a))
        differ = [
            f"{k} ({_differing_fields(a[k], b[k])})"
            for k in sorted(set(a) & set(b))
            if not features_equal_for_merge({k: a[k]}, {k: b[k]})
        ]
        hint, mapping = _hint(only_main, only_other, differ)
        raise FeatureMismatchError(
            f"{name} does not match the main dataset's features: only in main {only_main}, only in the "
            f"{what} {only_other}, different {differ}. {hint}",
            mapping,
        )
    if main.meta.fps != other.meta.fps:
        raise SBRError(
            f"{name} runs at {other.meta.fps} fps and the main one at {main.meta.fps} fps; resample one of "
            "them so both have the same fps."
        )


def _hint(only_main: list[str], only_other: list[str], differ: list[str]) -> tuple[str, str | None]:
    """What to do about a mismatch, and the mapping that fits (the command layer names its flag), if one
    does; else record with the same robot."""
    if any(k.startswith(IMAGE_PREFIX) for k in only_main) and any(
        k.startswith(IMAGE_PREFIX) for k in only_other
    ):
        return "If a camera is only named differently, map it (a camera map, OTHER=MAIN).", "camera_map"
    if only_main and only_other:
        return "If a feature is only named differently, map it (a feature map, OTHER=MAIN).", "feature_map"
    if any("names" in d for d in differ):
        return (
            "If joints are only named differently (same order), map them (a joint map, OTHER=MAIN); "
            "dimensions in another order need the dataset re-recorded or converted.",
            "joint_map",
        )
    return "All datasets of a run must be recorded with the same robot and cameras.", None
