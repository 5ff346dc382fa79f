"""Motion capture: the BVH, ASF/AMC and DeepMimic readers, one format table from a file to a rig,
the conversion onto the shared skeleton and pose vector, forward kinematics and the dataset
registry. Imports nothing of the model or the trackers."""
