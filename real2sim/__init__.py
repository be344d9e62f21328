"""real2sim: RGB-D capture in, simulation-ready MuJoCo / USD digital twin out.

`real2sim.load(out_dir)` opens a build for policy code (see `real2sim.twin`).
"""

__version__ = "0.2.0"
__all__ = ["Twin", "load"]


def __getattr__(name: str):
    if name in __all__:  # lazily: importing any real2sim module must not load the library API
        from real2sim import twin

        return getattr(twin, name)
    raise AttributeError(f"module 'real2sim' has no attribute {name!r}")
