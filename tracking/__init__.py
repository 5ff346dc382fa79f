"""Motion capture, skeleton and forward kinematics, body model, cameras, silhouettes, the chamfer
likelihood, the trackers (MHT, APF, GPLVM-PF) and HumanEva-style evaluation."""
