"""What every `lerobot-sbr` command's draccus config tree shares: old flag spellings rewritten into dotted
keys (:mod:`.spellings`), ``--config_path`` files type-checked (:mod:`.config_file`), and parse errors as one
line (:mod:`.parsing`)."""
