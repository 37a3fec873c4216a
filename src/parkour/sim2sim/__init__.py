"""Sim-to-sim evaluation of an exported (ONNX) policy through the robot runtime (parkour.deploy) on
MuJoCo C, with the episode randomization."""
