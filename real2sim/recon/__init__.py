"""Reconstruction backends behind one interface (base.Reconstructor)."""

from real2sim.recon.base import Observation, Reconstruction, get_reconstructor

__all__ = ["Observation", "Reconstruction", "get_reconstructor"]
