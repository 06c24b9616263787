"""The `lerobot-sbr retrieve` command, glue only: :mod:`.config` (the options, each with its flag),
:mod:`.pipeline` (the run as named steps) and :mod:`.command` (the parser and the CLI entry).

The pipeline calls :mod:`lerobot_sbr.datasets` to read and write, and :mod:`lerobot_sbr.engine` to embed
and search.
"""
