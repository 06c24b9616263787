"""Generated datasets and simulated benchmarks (MetaWorld needs ``.[sim]``: metaworld 3.0-3.1, mujoco 3.3.0).

- :mod:`lerobot_sbr.sim.toy_reach`: the embedded toy-reach dataset (a 2-D point arm; no simulator needed).
- :mod:`lerobot_sbr.sim.command`: ``lerobot-sbr make-dataset toy-reach|metaworld|pointmaze``, parsed into
  the config tree of :mod:`lerobot_sbr.sim.make_dataset_config`.
- :mod:`lerobot_sbr.sim.metaworld_sim`: MetaWorld tasks with seeded, deterministic resets, the scripted
  experts and a fast off-screen renderer (no shadows, reflections or MSAA).
- :mod:`lerobot_sbr.sim.metaworld_data`: the mixed-quality dataset generator behind
  ``lerobot-sbr make-dataset metaworld``.
- :mod:`lerobot_sbr.sim.metaworld_env`: the ``sbr_metaworld`` env type of ``lerobot-eval``, with the
  observation layout of the generated datasets.

Importing this package (or :mod:`lerobot_sbr.sim.metaworld_env`) does not import MetaWorld or MuJoCo;
they are imported when an environment is first built.
"""
