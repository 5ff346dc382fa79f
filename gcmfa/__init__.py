"""gcmfa: VB globally coordinated mixtures of factor analyzers and latent-space body tracking.

Subpackages (installed from the top-level folders of the checkout):

- :mod:`gcmfa.models`    the NumPyro generative model and its priors,
- :mod:`gcmfa.inference` coordinate-ascent VB, the bound, model selection, SVI, ArviZ export,
- :mod:`gcmfa.tracking`  mocap, body model, cameras, silhouettes, likelihood, trackers.

Imports flow one way: ``models <- inference <- tracking``.
"""

__version__ = "0.1.0"
