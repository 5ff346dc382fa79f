"""Sub-commands of the gcmfa command line (see gcmfa.cli)."""
