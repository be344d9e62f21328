"""Reconstructor registry: backend name → its class, imported only when that backend is asked for.

It sits above every backend (they import `recon.base`, never this module), so the import graph has
no cycle. A new backend is one entry here and a name in `config.ReconstructorName`.
"""

from __future__ import annotations

import importlib

from real2sim.errors import Real2SimError
from real2sim.recon.base import Reconstructor

BACKENDS: dict[str, str] = {
    "geometric": "real2sim.recon.geometric:GeometricReconstructor",
    "naive": "real2sim.recon.geometric:NaiveHullReconstructor",
    "recgen": "real2sim.recgen.backend:RecGenReconstructor",  # torch only when asked for
    "import": "real2sim.recon.imported:ImportedReconstructor",
}


def get_reconstructor(name: str, config) -> Reconstructor:
    """The backend `name` ('geometric', 'naive', 'recgen', 'import') built from a ReconConfig."""
    if name not in BACKENDS:
        raise Real2SimError(f"--reconstructor: unknown backend {name!r} (valid: {', '.join(BACKENDS)})")
    module, cls = BACKENDS[name].split(":")
    return getattr(importlib.import_module(module), cls)(config)
