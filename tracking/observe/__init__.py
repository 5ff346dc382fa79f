"""Observation: the capsule body model, calibrated cameras, silhouette rendering and noise, frame
preprocessing, the chamfer likelihood, sequence folders and overlays. Built on :mod:`..mocap`."""
