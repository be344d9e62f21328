"""A content-addressed on-disk cache (reconstructions, CoACD hulls)."""

from __future__ import annotations

import contextlib
import hashlib
import os
import pickle
import tempfile
from pathlib import Path

import numpy as np


def default_cache_dir() -> Path:
    env = os.environ.get("REAL2SIM_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "real2sim"


def digest(*parts) -> str:
    """SHA-256 of arrays, bytes, strings and numbers (arrays by dtype, shape and bytes)."""
    h = hashlib.sha256()
    for part in parts:
        if isinstance(part, np.ndarray):
            arr = np.ascontiguousarray(part)
            h.update(str((arr.dtype.str, arr.shape)).encode())
            h.update(arr.tobytes())
        elif isinstance(part, bytes):
            h.update(part)
        else:
            h.update(repr(part).encode())
        h.update(b"|")
    return h.hexdigest()


class Cache:
    """Pickled values under <root>/<namespace>/<key[:2]>/<key>.pkl; root None disables it."""

    def __init__(self, root: Path | None):
        self.root = Path(root) if root is not None else None

    def _path(self, namespace: str, key: str) -> Path:
        assert self.root is not None  # callers check self.root first
        return self.root / namespace / key[:2] / f"{key}.pkl"

    def contains(self, namespace: str, key: str) -> bool:
        return self.root is not None and self._path(namespace, key).is_file()

    def get(self, namespace: str, key: str):
        if self.root is None:
            return None
        path = self._path(namespace, key)
        try:
            with open(path, "rb") as f:
                return pickle.load(f)
        except FileNotFoundError:
            return None
        except Exception:  # a truncated or stale entry is a miss
            return None

    def put(self, namespace: str, key: str, value) -> None:
        if self.root is None:
            return
        path = self._path(namespace, key)
        tmp = None
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
            with os.fdopen(fd, "wb") as f:
                pickle.dump(value, f, protocol=pickle.HIGHEST_PROTOCOL)
            os.replace(tmp, path)
        except OSError:  # a full disk, or a cluster node without this folder: the build goes on uncached
            if tmp is not None:
                with contextlib.suppress(OSError):
                    os.unlink(tmp)
