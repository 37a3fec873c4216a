"""Evaluating trained policies in the training env: trial grids, rollouts, sweeps, the reward
breakdown."""
