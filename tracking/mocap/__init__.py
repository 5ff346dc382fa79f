"""Motion capture: the BVH, ASF/AMC and DeepMimic readers, the shared skeleton and pose vector,
forward kinematics and the dataset registry. Imports nothing of the model or the trackers."""
