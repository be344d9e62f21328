"""Simulation assets: watertight meshes, textures, collision hulls, mass properties."""
