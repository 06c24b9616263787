# `lerobot-sbr make-dataset --config_path configs/make_dataset/pointmaze_umaze.yaml --output.root DIR`:
# D4RL maze2d-style U-maze data, N_e = 5 planner experts and 100 random-goal episodes (the paper benchmark's
# maze settings, data seed 0). Command-line values override the file's, e.g. --generator.maze=medium.
generator:
  type: pointmaze
  maze: umaze
  n_expert: 5
  n_imperfect: 100
seed: 0
