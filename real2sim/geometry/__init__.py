"""Geometry: the Sim(3) type, pointmaps, the support plane and world frame."""
