"""Policies under the two-rate protocol: scripted expert, DPA-FTG (VQ-VAE, diffusion planner, GRU), baselines."""
