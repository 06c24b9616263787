"""2-D maps of the stored latents: PCA (default) and t-SNE, in numpy (no scikit-learn needed)."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from lerobot_sbr.errors import SBRError

logger = logging.getLogger(__name__)

LATENT_MAPS: tuple[str, ...] = ("pca", "tsne")
TSNE_MAX_POINTS = 1500


@dataclass
class LatentMap:
    """2-D coordinates of every frame and how they were made.

    Attributes:
        coords: Shape (N, 2), float32.
        method: ``pca`` or ``tsne``.
        description: One line for titles, e.g. "PCA: 71% of the variance".
    """

    coords: np.ndarray
    method: str
    description: str


def pca(x: np.ndarray, dims: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Principal-component projection of the rows of ``x``.

    Args:
        x: Shape (N, D).
        dims: Components to keep (padded with zeros when D or N is smaller).

    Returns:
        ``(coords, explained)``: the projection, shape (N, dims), and the fraction of the variance each
        component explains, shape (dims,). Signs are fixed so each component's largest loading is positive.
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or len(x) == 0:
        raise SBRError(f"PCA needs a non-empty (N, D) array, got shape {x.shape}.")
    centred = x - x.mean(axis=0)
    _, s, vt = np.linalg.svd(centred, full_matrices=False)
    k = min(dims, vt.shape[0])
    components = vt[:k]
    signs = np.sign(components[np.arange(k), np.abs(components).argmax(axis=1)])
    components = components * np.where(signs == 0, 1.0, signs)[:, None]
    coords = np.zeros((len(x), dims))
    coords[:, :k] = centred @ components.T
    total = float((s**2).sum())
    explained = np.zeros(dims)
    if total > 0:
        explained[:k] = s[:k] ** 2 / total
    return coords, explained


def _squared_distances(x: np.ndarray) -> np.ndarray:
    sq = (x * x).sum(axis=1)
    d2 = sq[:, None] + sq[None, :] - 2.0 * (x @ x.T)
    np.maximum(d2, 0.0, out=d2)
    np.fill_diagonal(d2, 0.0)
    return d2


def _joint_probabilities(
    d2: np.ndarray, perplexity: float, tol: float = 1e-5, iters: int = 100
) -> np.ndarray:
    """Symmetric t-SNE affinities P: per row, a Gaussian whose entropy matches log(perplexity)."""
    n = len(d2)
    target = np.log(perplexity)
    beta = np.ones(n)
    lo = np.full(n, -np.inf)
    hi = np.full(n, np.inf)
    mask = ~np.eye(n, dtype=bool)
    # Distances relative to each row's nearest neighbour keep exp() in range.
    d2_row = np.where(mask, d2, np.inf)
    d2_row = d2_row - d2_row.min(axis=1, keepdims=True)
    p = np.zeros_like(d2)
    for _ in range(iters):
        p = np.exp(-d2_row * beta[:, None])
        sum_p = p.sum(axis=1)
        entropy = np.log(sum_p) + beta * (np.where(mask, d2_row, 0.0) * p).sum(axis=1) / sum_p
        diff = entropy - target
        if np.all(np.abs(diff) < tol):
            break
        up = diff > 0  # entropy too high: narrower Gaussian, larger beta
        lo = np.where(up, beta, lo)
        hi = np.where(up, hi, beta)
        beta = np.where(
            up,
            np.where(np.isinf(hi), beta * 2.0, (beta + hi) / 2.0),
            np.where(np.isinf(lo), beta / 2.0, (beta + lo) / 2.0),
        )
    p /= p.sum(axis=1, keepdims=True)
    p = (p + p.T) / (2.0 * n)
    return np.maximum(p, 1e-12)


def tsne_exact(
    x: np.ndarray,
    perplexity: float = 30.0,
    iterations: int = 750,
    seed: int = 0,
    exaggeration: float = 12.0,
    exaggeration_iterations: int = 250,
) -> np.ndarray:
    """Exact t-SNE (van der Maaten and Hinton, 2008) of the rows of ``x``; O(N²) memory and time per step.

    PCA initialisation (so results are deterministic), early exaggeration, momentum 0.5 then 0.8, per-
    parameter gains, learning rate max(N / exaggeration / 4, 50) as in scikit-learn's "auto".

    Args:
        x: Shape (N, D), N >= 2.
        perplexity: Effective number of neighbours (capped at (N - 1) / 3).
        iterations: Gradient steps in all.
        seed: Seed of the tiny jitter added to the PCA start.
        exaggeration: Early-exaggeration factor.
        exaggeration_iterations: Steps with exaggeration.

    Returns:
        Shape (N, 2).
    """
    x = np.asarray(x, dtype=np.float64)
    n = len(x)
    if n < 2:
        return np.zeros((n, 2))
    perplexity = max(1.0, min(perplexity, (n - 1) / 3.0))
    p = _joint_probabilities(_squared_distances(x), perplexity)
    init, _ = pca(x, 2)
    scale = init[:, 0].std()
    rng = np.random.default_rng(seed)
    y = init / (scale if scale > 0 else 1.0) * 1e-4 + rng.normal(scale=1e-6, size=(n, 2))
    update = np.zeros_like(y)
    gains = np.ones_like(y)
    lr = max(n / exaggeration / 4.0, 50.0)
    # float32 and in-place updates: each step touches a handful of N x N arrays.
    p32 = p.astype(np.float32)
    p_exaggerated = p32 * np.float32(exaggeration)
    num = np.empty((n, n), dtype=np.float32)
    pq = np.empty((n, n), dtype=np.float32)
    for it in range(iterations):
        early = it < exaggeration_iterations
        momentum = 0.5 if early else 0.8
        y32 = y.astype(np.float32)
        sq = (y32 * y32).sum(axis=1)
        np.matmul(y32, y32.T, out=num)
        num *= -2.0
        num += sq[:, None]
        num += sq[None, :]
        num += 1.0
        np.reciprocal(num, out=num)
        np.fill_diagonal(num, 0.0)
        # q = num / sum(num); no clamping needed: q > 0 off the diagonal, and the diagonal of num is 0.
        np.divide(num, num.sum(dtype=np.float64), out=pq)
        np.subtract(p_exaggerated if early else p32, pq, out=pq)
        pq *= num
        grad = 4.0 * (pq.sum(axis=1, dtype=np.float64)[:, None] * y - (pq @ y32).astype(np.float64))
        same = (grad > 0) == (update > 0)
        gains = np.maximum(np.where(same, gains * 0.8, gains + 0.2), 0.01)
        update = momentum * update - lr * gains * grad
        y = y + update
        if logger.isEnabledFor(logging.DEBUG) and (it + 1) % 250 == 0:
            q = np.maximum(num / num.sum(dtype=np.float64), 1e-12)
            logger.debug("t-SNE step %d/%d: KL %.4f", it + 1, iterations, float((p * np.log(p / q)).sum()))
    return y - y.mean(axis=0)


def _place_by_neighbours(
    x_all: np.ndarray, sample: np.ndarray, y_sample: np.ndarray, k: int = 5, chunk: int = 4096
) -> np.ndarray:
    """Places each row of ``x_all`` at the distance-weighted mean of its ``k`` nearest sampled rows."""
    x_s = x_all[sample]
    sq_s = (x_s * x_s).sum(axis=1)
    k = min(k, len(sample))
    out = np.zeros((len(x_all), 2))
    for i in range(0, len(x_all), chunk):
        q = x_all[i : i + chunk]
        d2 = np.maximum((q * q).sum(axis=1)[:, None] + sq_s[None, :] - 2.0 * q @ x_s.T, 0.0)
        nn = np.argpartition(d2, k - 1, axis=1)[:, :k]
        d = np.sqrt(np.take_along_axis(d2, nn, axis=1))
        w = 1.0 / (d + 1e-9)
        out[i : i + chunk] = (w[:, :, None] * y_sample[nn]).sum(axis=1) / w.sum(axis=1, keepdims=True)
    out[sample] = y_sample
    return out


def tsne(
    x: np.ndarray,
    perplexity: float = 30.0,
    iterations: int = 750,
    seed: int = 0,
    max_points: int = TSNE_MAX_POINTS,
) -> np.ndarray:
    """t-SNE of the rows of ``x``; above ``max_points`` rows, of a random subsample, the rest placed by
    their nearest sampled neighbours in the input space (exact t-SNE costs O(N²) per step).

    Inputs wider than 50 dimensions are first reduced to 50 by PCA, as is usual.

    Returns:
        Shape (N, 2).
    """
    x = np.asarray(x, dtype=np.float64)
    if x.shape[1] > 50:
        x, _ = pca(x, 50)
    if len(x) <= max_points:
        return tsne_exact(x, perplexity, iterations, seed)
    rng = np.random.default_rng(seed)
    sample = np.sort(rng.choice(len(x), size=max_points, replace=False))
    logger.info(
        "t-SNE on %d of %d frames (exact t-SNE is quadratic); the others are placed by their nearest "
        "sampled neighbours.",
        max_points,
        len(x),
    )
    y_sample = tsne_exact(x[sample], perplexity, iterations, seed)
    return _place_by_neighbours(x, sample, y_sample)


def latent_map(latents: np.ndarray, method: str = "pca", seed: int = 0) -> LatentMap:
    """The 2-D map of every frame's latent.

    Args:
        latents: Shape (N, D).
        method: ``pca`` or ``tsne``.
        seed: Seed of the t-SNE.
    """
    if method not in LATENT_MAPS:
        raise SBRError(f"Unknown latent map {method!r}; choose one of {', '.join(LATENT_MAPS)}.")
    latents = np.asarray(latents, dtype=np.float64)
    if not np.isfinite(latents).all():
        raise SBRError("The stored latents hold NaN or inf; re-run `lerobot-sbr retrieve`.")
    if method == "pca":
        coords, explained = pca(latents, 2)
        description = f"PCA of {latents.shape[1]} dims, {100 * explained.sum():.0f}% of the variance"
    else:
        coords = tsne(latents, seed=seed)
        sub = "" if len(latents) <= TSNE_MAX_POINTS else f" on {TSNE_MAX_POINTS} sampled frames"
        description = f"t-SNE of {latents.shape[1]} dims{sub}"
    return LatentMap(coords.astype(np.float32), method, description)
