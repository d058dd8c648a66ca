"""AMASS loading, SMPL kinematics, synthetic clips, retargeting to the H1, the motion library."""
