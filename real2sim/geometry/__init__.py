"""Geometry: the Sim(3) type and pointmaps (pure functions of arrays; no real2sim imports)."""
