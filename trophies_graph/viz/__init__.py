"""Plots of estimates (matplotlib, headless): trajectories, errors, scenes."""
