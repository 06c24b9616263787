"""An ILID-style baseline: select imperfect transitions by their resulting states (arrays in, arrays out).

ILID (Yue et al., "Leveraging imperfect demonstrations via resulting states") trains a discriminator between
expert and imperfect states and keeps an imperfect transition (s_t, a_t) when the state it leads to is
expert-like, or becomes expert-like within K steps. Here: a class-balanced MLP discriminator on the
standardised states; a frame is expert-like when the discriminator's probability exceeds ``threshold``;
frame t is selected when one of s_{t+1}..s_{t+K} (same episode) is expert-like, and the smallest such
lookahead j gives its step j-1 and weight γ^(j-1), so results slot into the same output as SBR's.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

from lerobot_sbr.constants import NOT_RETRIEVED
from lerobot_sbr.engine.layers import mlp
from lerobot_sbr.engine.search import SearchResult, step_weights
from lerobot_sbr.errors import ParameterError, SBRError

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class IlidConfig:
    """Parameters of the ILID-style selection.

    Attributes:
        k: Lookahead K >= 1.
        gamma: Weight decay γ in (0, 1] per step of lookahead.
        threshold: Discriminator probability above which a state is expert-like.
        input_noise: Std of Gaussian noise added to the (standardised) inputs in training, so the
            discriminator learns the expert state region rather than memorising the few expert frames.
        weight_decay: AdamW weight decay of the discriminator.
        hidden_dim: Discriminator width.
        steps: Discriminator gradient steps.
        batch_size: Samples per class per step.
        lr: Adam learning rate.
        seed: Seed.
    """

    k: int = 10
    gamma: float = 0.9
    threshold: float = 0.5
    input_noise: float = 0.2
    weight_decay: float = 1e-3
    hidden_dim: int = 128
    steps: int = 1000
    batch_size: int = 128
    lr: float = 1e-3
    seed: int = 0

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raises :class:`ParameterError` naming the first field out of range; construction runs it too."""
        if self.k < 1:
            raise ParameterError("k", f"k (K, the lookahead) must be >= 1, got {self.k}.")
        if not 0 < self.gamma <= 1:
            raise ParameterError("gamma", f"gamma (γ) must be in (0, 1], got {self.gamma}.")
        if not 0 < self.threshold < 1:
            raise ParameterError(
                "threshold",
                f"threshold (the discriminator's expert probability) must be in (0, 1), "
                f"got {self.threshold}.",
            )


def train_discriminator(
    expert_states: np.ndarray, imperfect_states: np.ndarray, config: IlidConfig, progress: bool = True
) -> nn.Module:
    """A class-balanced MLP classifier, expert (1) vs imperfect (0); returns it in eval mode."""
    torch.manual_seed(config.seed)
    generator = torch.Generator().manual_seed(config.seed)
    x_e = torch.as_tensor(np.asarray(expert_states, np.float32))
    x_o = torch.as_tensor(np.asarray(imperfect_states, np.float32))
    model = mlp(x_e.shape[1], config.hidden_dim, 1, num_layers=2, layer_norm=False)
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    loss_fn = nn.BCEWithLogitsLoss()
    labels = torch.cat([torch.ones(config.batch_size), torch.zeros(config.batch_size)])
    for _ in tqdm(range(config.steps), desc="Training discriminator", disable=not progress):
        i_e = torch.randint(len(x_e), (config.batch_size,), generator=generator)
        i_o = torch.randint(len(x_o), (config.batch_size,), generator=generator)
        inputs = torch.cat([x_e[i_e], x_o[i_o]])
        inputs = inputs + config.input_noise * torch.randn(inputs.shape, generator=generator)
        logits = model(inputs).squeeze(-1)
        loss = loss_fn(logits, labels)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    return model.eval()


def select_by_resulting_states(
    expert_like: np.ndarray, episode_index: np.ndarray, k: int, gamma: float
) -> tuple[np.ndarray, np.ndarray]:
    """Step and weight of each frame: selected when a state 1..k frames ahead (same episode) is expert-like.

    Args:
        expert_like: Boolean per imperfect frame, episodes contiguous and in time order.
        episode_index: Episode of each frame.
        k: Lookahead.
        gamma: Weight decay per lookahead step.

    Returns:
        ``(step, weight)``: step j-1 for the smallest lookahead j that reaches an expert-like state,
        ``NOT_RETRIEVED`` otherwise; weight γ^step (0 when not selected).
    """
    n = len(expert_like)
    step = np.full(n, NOT_RETRIEVED, dtype=np.int64)
    for j in range(k, 0, -1):  # smaller lookaheads overwrite larger ones
        ahead = np.zeros(n, dtype=bool)
        if j < n:
            ahead[:-j] = expert_like[j:] & (episode_index[j:] == episode_index[:-j])
        step[ahead] = j - 1
    weight = step_weights(step, gamma)
    return step, weight


@torch.no_grad()
def ilid_select(
    expert_states: np.ndarray,
    imperfect_states: np.ndarray,
    imperfect_episode_index: np.ndarray,
    config: IlidConfig,
    progress: bool = True,
) -> SearchResult:
    """Runs the ILID-style selection; returns a :class:`SearchResult` like the SBR search does.

    ``f_values`` holds one row: the discriminator's expert probability of each imperfect frame, and
    ``radius`` is the probability threshold.
    """
    if len(expert_states) == 0 or len(imperfect_states) == 0:
        raise SBRError("ILID needs both expert and imperfect frames.")
    with torch.enable_grad():
        model = train_discriminator(expert_states, imperfect_states, config, progress)
    prob = torch.sigmoid(model(torch.as_tensor(np.asarray(imperfect_states, np.float32))).squeeze(-1)).numpy()
    expert_like = prob > config.threshold
    episode_index = np.asarray(imperfect_episode_index)
    step, weight = select_by_resulting_states(expert_like, episode_index, config.k, config.gamma)
    counts = [int((step == j).sum()) for j in range(config.k)]
    logger.info(
        "ILID: %d expert-like imperfect frames, selected per lookahead step %s",
        int(expert_like.sum()),
        counts,
    )
    return SearchResult(
        step=step,
        weight=weight,
        f_values=prob[None, :].astype(np.float32),
        radius=config.threshold,
        d_min=float(prob.min()),
        d_max=float(prob.max()),
        counts=counts,
        reached_counts=[int(expert_like.sum())],
        expert_like=expert_like,
    )
