"""Numbers as the text of an XML attribute (MJCF, URDF): space-separated, `digits` significant."""

from __future__ import annotations

import numpy as np


def numbers_text(values, digits: int = 9) -> str:
    """"1 0.5 -2e-07" for [1, 0.5, -2e-7]: every value of an array-like, flattened."""
    return " ".join(f"{float(v):.{digits}g}" for v in np.ravel(values))
