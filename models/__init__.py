"""The generative model of a globally coordinated mixture of factor analyzers (GCMFA), its priors
and a synthetic-data sampler. The single source of truth of the model (paper Sect. 4-5, Table 3)."""
