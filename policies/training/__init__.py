"""Training of DPA-FTG's three stages (VQ-VAE, planner, motion) on recorded episodes; a reusable trainer loop."""
