"""Inference for the GCMFA: coordinate-ascent VB with the exact bound, model selection, mappings,
NumPyro SVI and ArviZ export."""
