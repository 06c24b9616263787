"""Everything that touches a LeRobotDataset (mirrors ``lerobot/datasets/``).

- :mod:`.reading`: a dataset read into per-frame arrays; the expert-episode rules.
- :mod:`.camera_frames`: episode video frames decoded chunk by chunk.
- :mod:`.camera_features`: camera frames turned into state blocks (frozen encoders or scratch frames).
- :mod:`.feature_cache`: the on-disk cache of those features.
- :mod:`.writing`: the output dataset written through LeRobot's writer, staged and moved into place.
- :mod:`.episode_writer`: a dataset written episode by episode from arrays (generated datasets, tests).
- :mod:`.retrieval_output`: the report and per-frame arrays beside the output.
- :mod:`.dataset_card`: the output's dataset card (text, metadata, figures) and keeping it on push.
- :mod:`.staging`: outputs staged beside the target and moved into place; leftovers of killed runs.
- :mod:`.video_ranges`, :mod:`.data_rows`: the output's videos as ranges of the source's files, its parquet.
"""
