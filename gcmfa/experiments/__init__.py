"""Experiments that reproduce the paper's tables and figures; called by bench/ scripts and the demo."""
