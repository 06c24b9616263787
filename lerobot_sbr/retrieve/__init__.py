"""The `lerobot-sbr retrieve` command, glue only: options, the pipeline of named steps, the CLI entry.

The pipeline calls :mod:`lerobot_sbr.datasets` to read and write, and :mod:`lerobot_sbr.engine` to embed
and search.
"""
