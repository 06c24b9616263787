"""Per-block standardisation of state vectors (method.md, "Data")."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lerobot_sbr.errors import SBRError

_MIN_STD = 1e-6


def check_finite(
    name: str,
    values: np.ndarray,
    episode_index: np.ndarray | None = None,
    frame_index: np.ndarray | None = None,
) -> None:
    """Raises :class:`SBRError` naming where the first NaN or infinity of ``values`` is.

    Without ``episode_index`` and ``frame_index`` the message names rows; with them it names the episodes
    and the first bad frame (and ``name``, in quotes, as a dataset feature).

    Args:
        name: What the array holds, for the message.
        values: Array of shape (N, ...) to check.
        episode_index: Episode of each row, shape (N,); give it with ``frame_index``.
        frame_index: Frame of each row within its episode, shape (N,).
    """
    if (episode_index is None) != (frame_index is None):
        raise ValueError("Give both episode_index and frame_index, or neither.")
    values = np.asarray(values)
    if not values.size or np.isfinite(values).all():
        return
    bad_rows = np.flatnonzero(~np.isfinite(values.reshape(len(values), -1)).all(axis=1))
    if episode_index is None:
        raise SBRError(
            f"{name} holds NaN or inf in {len(bad_rows)} row(s), first at row {int(bad_rows[0])}. "
            "Clean or drop those frames (e.g. with lerobot's delete_episodes) before retrieval."
        )
    episode_index, frame_index = np.asarray(episode_index), np.asarray(frame_index)
    episodes = sorted(set(episode_index[bad_rows].tolist()))
    first = bad_rows[0]
    raise SBRError(
        f"'{name}' holds NaN or inf in {len(bad_rows)} frame(s) of episode(s) {episodes[:10]} "
        f"(first: episode {episode_index[first]}, frame {frame_index[first]}). Remove those episodes with "
        "lerobot.datasets.delete_episodes, or fix the recording, before retrieval."
    )


@dataclass
class BlockStandardizer:
    """Standardises each dimension over all frames, then scales each block by 1/sqrt(its width).

    After the per-dimension z-score every block of width ``w`` has an expected squared norm of ``w``;
    dividing by ``sqrt(w)`` gives every block the same expected squared norm (1), so a 512-d image
    feature does not dominate a 7-d proprioception vector in distances or in the reconstruction loss.

    Attributes:
        block_names: Name of each block, in column order.
        block_dims: Width of each block, in column order.
        mean: Per-column mean, shape (D,).
        scale: Per-column divisor (std times sqrt of the block width), shape (D,).
    """

    block_names: list[str]
    block_dims: list[int]
    mean: np.ndarray
    scale: np.ndarray

    @classmethod
    def fit(cls, values: np.ndarray, block_dims: list[int], block_names: list[str] | None = None):
        """Fits the statistics on ``values`` of shape (N, D), with ``sum(block_dims) == D``."""
        values = np.asarray(values, dtype=np.float64)
        if values.ndim != 2 or values.shape[0] == 0:
            raise SBRError(f"Expected a non-empty (frames, dims) array of states, got shape {values.shape}.")
        if sum(block_dims) != values.shape[1]:
            raise SBRError(f"Block widths {block_dims} do not add up to the state width {values.shape[1]}.")
        check_finite("states", values)
        block_names = block_names or [f"block_{i}" for i in range(len(block_dims))]
        mean = values.mean(axis=0)
        std = values.std(axis=0)
        std = np.where(std < _MIN_STD, 1.0, std)
        widths = np.concatenate([np.full(d, float(d)) for d in block_dims]) if block_dims else np.zeros(0)
        return cls(list(block_names), list(block_dims), mean, std * np.sqrt(widths))

    def transform(self, values: np.ndarray) -> np.ndarray:
        """Returns the standardised ``values`` as float32."""
        values = np.asarray(values, dtype=np.float64)
        return ((values - self.mean) / self.scale).astype(np.float32)

    def to_dict(self) -> dict:
        """Returns a JSON-serialisable description of the fitted statistics."""
        return {
            "block_names": self.block_names,
            "block_dims": self.block_dims,
            "mean": self.mean.tolist(),
            "scale": self.scale.tolist(),
        }


def standardize_actions(actions: np.ndarray) -> np.ndarray:
    """Z-scores each action dimension over all frames (constant dimensions become 0)."""
    actions = np.asarray(actions, dtype=np.float64)
    check_finite("actions", actions)
    std = actions.std(axis=0)
    std = np.where(std < _MIN_STD, 1.0, std)
    return ((actions - actions.mean(axis=0)) / std).astype(np.float32)
