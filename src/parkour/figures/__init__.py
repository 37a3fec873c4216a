"""Figures: training curves and the ablation's plots."""
