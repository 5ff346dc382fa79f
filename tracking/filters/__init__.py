"""Filters: the tracker protocol and its registry, the MHT (paper Algorithm 2), the annealed particle
filter and the GPLVM particle filter, with their dynamics and resamplers. Built on :mod:`..observe`."""
