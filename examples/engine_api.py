"""The retrieval engine on plain arrays, without LeRobot: embed states with the world model, then search.

Run: python examples/engine_api.py
"""

import numpy as np

from lerobot_sbr.engine.search import SearchConfig, backward_search
from lerobot_sbr.engine.segments import group_segments
from lerobot_sbr.engine.standardize import BlockStandardizer, standardize_actions
from lerobot_sbr.engine.world_model_training import WorldModelConfig, embed


def main() -> None:
    rng = np.random.default_rng(0)
    # 4 expert episodes walking from around (1, 1) to the origin, 8 imperfect ones wandering randomly and
    # then walking to the origin too.
    episodes, actions, episode_index, is_expert = [], [], [], []
    for ep in range(12):
        expert = ep < 4
        start = rng.normal(1.0, 0.1, size=2) if expert else rng.normal(3.0, 1.0, size=2)
        x, path, acts = start, [], []
        for t in range(40):
            a = -0.1 * x / max(np.linalg.norm(x), 1e-6) if expert or t > 20 else rng.normal(0, 0.2, size=2)
            path.append(x.copy())
            acts.append(a)
            x = x + a
        episodes.append(np.array(path))
        actions.append(np.array(acts))
        episode_index += [ep] * 40
        is_expert += [expert] * 40
    states = np.concatenate(episodes)
    episode_index = np.array(episode_index)
    is_expert = np.array(is_expert)

    std_states = BlockStandardizer.fit(states, [2], ["position"]).transform(states)
    latents, _, log = embed(
        std_states,
        standardize_actions(np.concatenate(actions)),
        episode_index,
        config=WorldModelConfig(steps=300, hidden_dim=64),
        progress=False,
    )
    result = backward_search(
        latents[is_expert], latents[~is_expert], episode_index[~is_expert], SearchConfig(delta=0.9, k=10)
    )
    print(f"world model loss {log.losses[0]:.3f} -> {log.losses[-1]:.3f}; radius {result.radius:.3f}")
    print("retrieved per step:", result.counts, "total:", result.num_retrieved)
    frame_index = np.tile(np.arange(40), 12)[~is_expert]
    segments = group_segments(
        result.step,
        {ep: 40 for ep in range(12)},
        episode_index[~is_expert],
        frame_index,
        context_before=0,
        context_after=9,
    )
    for seg in segments:
        print(
            f"episode {seg.source_episode}: frames {seg.first_retrieved}-{seg.last_retrieved} "
            f"({seg.num_retrieved} retrieved, steps {seg.steps[0]}..{seg.steps[-1]})"
        )


if __name__ == "__main__":
    main()
