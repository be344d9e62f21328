"""real2sim: RGB-D capture in, simulation-ready MuJoCo / USD digital twin out."""

__version__ = "0.1.0"
