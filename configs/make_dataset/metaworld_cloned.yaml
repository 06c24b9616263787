# `lerobot-sbr make-dataset --config_path configs/make_dataset/metaworld_cloned.yaml --output.root DIR`:
# the cloned-manipulation data of configs/benchmark/paper_cloned.json for one task (N_e = 10, D4RL-style
# cloned imperfect episodes, state only, data seed 0); --generator.task=push-v3 for another task.
generator:
  type: metaworld
  task: pick-place-v3
  n_expert: 10
  n_imperfect: 100
  mix: [cloned]
  image_size: 0
seed: 0
