"""The retrieval engine: arrays in, arrays out (numpy and torch only; it never imports LeRobot).

- :mod:`.standardize`: per-block z-scoring of states and actions, and the NaN/inf check.
- :mod:`.layers`: the MLP builder the models share.
- :mod:`.world_model`, :mod:`.world_model_training`: the latent world model (paper eq. 3) and its training.
- :mod:`.search`: the K-step backward state-based search (paper eq. 4-8).
- :mod:`.segments`: retrieved frames grouped into output segments with weights and context.
- :mod:`.ilid`: the ILID-style baseline (a state discriminator instead of the search).
"""
