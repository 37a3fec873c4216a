"""The physics layer: configs (JAX-free), the Go2 + terrain model, the PD law, the per-env
parameters and readout, and the two backends (MJX, MuJoCo C)."""
