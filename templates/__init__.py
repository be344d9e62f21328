"""MJCF and USD scene templates (installed as the data package real2sim.templates; see setup.py)."""
