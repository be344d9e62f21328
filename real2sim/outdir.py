"""The build's output folder: only a previous build is ever replaced, the new one appears atomically,
and nothing of a build that died is left behind."""

from __future__ import annotations

import ctypes
import hashlib
import json
import math
import os
import re
import secrets
import shutil
import socket
import tempfile
import time
from pathlib import Path

import numpy as np

from real2sim.errors import OutputError
from real2sim.manifest import GENERATOR
from real2sim.processes import pid_alive

BUILD_ENTRIES = frozenset({"scene.xml", "scene.usda", "objects", "assets", "manifest.json", "report.json",
                           "preview.png"})
"""What a 0.1 build (whose manifest has no file list) writes at its top level."""
PARTIAL_MARK = ".real2sim-partial"
"""File inside a folder that is being written (removed just before it is renamed into place)."""
_STAGING = re.compile(r"\.(?P<name>.+)\.(?:tmp|old)-(?P<pid>\d+)-[0-9a-f]+")


def is_build(path: Path) -> bool:
    """A folder real2sim wrote: a manifest.json of ours (current, or a 0.1 one without the generator key)."""
    try:
        manifest = json.loads((Path(path) / "manifest.json").read_text())
    except (OSError, ValueError, RecursionError):  # unreadable, not JSON, nested too deeply: not ours
        return False
    if not isinstance(manifest, dict):
        return False
    return manifest.get("generator") == GENERATOR or {"format_version", "objects", "T_world_capture"} <= set(manifest)


def check_output(out: Path, capture_root: Path, force: bool = False) -> Path:
    """The absolute output path, if building into it loses nothing the user has; else OutputError.

    Replaceable: a missing path, an empty folder, or a previous build exactly as it was written (the
    files its manifest lists, unchanged); with force also any other folder or file. Never the capture, a
    folder that contains it, or a path inside it.
    """
    out = Path(os.path.abspath(out))
    capture = Path(capture_root).resolve()
    target = out.resolve()
    if target == capture or target in capture.parents:
        raise OutputError(f"{out}: is the capture {'folder' if target == capture else 'folder’s parent'}; "
                          "choose another --out")
    if capture in target.parents:  # the input stays as it was: nothing is added to it either
        raise OutputError(f"{out}: is inside the capture folder {capture}; choose another --out")
    if os.path.lexists(out):
        problem = _not_replaceable(out)
        if problem and not force:
            raise OutputError(f"{out}: {problem}; choose another --out or pass --force")
    check_writable(out.parent)
    return out


def is_unchanged_build(out: Path) -> bool:
    """Whether out is a real2sim build whose files are all as it wrote them (none added or changed)."""
    return out.is_dir() and not out.is_symlink() and is_build(out) and not _not_replaceable(out)


def _not_replaceable(out: Path) -> str:
    """Why replacing `out` could lose the user's files ('' when it cannot)."""
    if out.is_symlink():
        return "exists (a symbolic link) and is not a real2sim build"
    if not out.is_dir():
        return "exists (a file) and is not a real2sim build"
    entries = sorted(p.name for p in out.iterdir())
    if not entries:
        return ""
    if not is_build(out):
        return "exists and is not a real2sim build"
    written = json.loads((out / "manifest.json").read_text()).get("files")
    if not isinstance(written, dict):  # a 0.1 build: only its top-level names can be checked
        foreign = [e for e in entries if e not in BUILD_ENTRIES]
        changed: list[str] = []
    else:
        present = file_digests(out)
        foreign = sorted(set(present) - set(written))
        changed = sorted(f for f in set(present) & set(written) if present[f] != written[f])
    if foreign:
        return f"is a real2sim build with files it did not write ({_some(foreign)})"
    if changed:
        return f"is a real2sim build whose files were changed since ({_some(changed)})"
    return ""


def _some(names: list[str]) -> str:
    return ", ".join(names[:3]) + (", ..." if len(names) > 3 else "")


def file_digests(root: Path) -> dict[str, str]:
    """relative path → SHA-256 of every file under root but manifest.json (which lists them)."""
    out = {}
    for path in sorted(Path(root).rglob("*")):
        rel = path.relative_to(root).as_posix()
        if rel not in ("manifest.json", PARTIAL_MARK) and (path.is_file() or path.is_symlink()):
            out[rel] = hashlib.sha256(path.read_bytes() if path.is_file() else b"symlink").hexdigest()
    return out


def check_writable(folder: Path) -> None:
    """The nearest existing ancestor of folder must be a directory we can create entries in."""
    existing = folder
    while not os.path.lexists(existing) and existing.parent != existing:
        existing = existing.parent
    if not existing.is_dir():  # a file, or a link to nothing
        raise OutputError(f"{existing}: not a directory (on the --out path)")
    try:
        probe = tempfile.mkdtemp(prefix=".real2sim-probe-", dir=existing)
        os.rmdir(probe)
    except OSError as exc:
        raise OutputError(f"{existing}: cannot write there ({exc.strerror or exc})") from None


def remove_stale(parent: Path) -> list[Path]:
    """Remove the staging folders of builds that died (killed mid-write) in parent; returns them."""
    removed: list[Path] = []
    if not parent.is_dir():
        return removed
    for path in parent.iterdir():
        match = _STAGING.fullmatch(path.name)
        if not match or not path.is_dir() or path.is_symlink() or pid_alive(int(match["pid"])):
            continue
        # A pid means something on this host only: a staging folder of another machine or container
        # sharing the disk is left alone (its marker names its host), and an unmarked one (a swapped-out
        # previous build) is removed only when it is a day old.
        mark = path / PARTIAL_MARK
        if mark.is_file():
            stale = mark.read_text().strip() in ("", socket.gethostname())
        else:
            stale = is_build(path) and time.time() - path.stat().st_mtime > 86400
        if stale:
            shutil.rmtree(path, ignore_errors=True)
            removed.append(path)
    return removed


class Staging:
    """A temporary folder beside `out` that becomes `out` in one rename when complete.

    The previous content of `out` stays in place until then (swapped atomically where the kernel
    can, renameat2 RENAME_EXCHANGE); on any error the temporary folder is removed. The folder's
    permissions follow the umask (mkdtemp alone gives 0700).
    """

    def __init__(self, out: Path, force: bool = False):
        self.out = Path(out)
        self.force = force
        self._made = [p for p in [self.out.parent, *self.out.parent.parents] if not os.path.lexists(p)]
        self.out.parent.mkdir(parents=True, exist_ok=True)
        remove_stale(self.out.parent)
        tag = f"{os.getpid()}-{secrets.token_hex(4)}"
        self.path = self.out.parent / f".{self.out.name}.tmp-{tag}"
        self.path.mkdir()
        (self.path / PARTIAL_MARK).write_text(socket.gethostname())  # whose build: see remove_stale
        umask = os.umask(0o022)
        os.umask(umask)
        os.chmod(self.path, 0o777 & ~umask)
        self._old = self.out.parent / f".{self.out.name}.old-{tag}"
        self.committed = False

    def __enter__(self) -> Staging:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if not self.committed:  # an error, Ctrl-C, or a forgotten commit: nothing half-written stays
            shutil.rmtree(self.path, ignore_errors=True)
            for parent in self._made:  # nor the parent folders made for it (deepest first)
                try:
                    parent.rmdir()
                except OSError:
                    break

    def commit(self) -> None:
        """Put the staged folder at `out`; the previous `out` (if any) is removed afterwards.

        Raises:
            OutputError: `out` changed while building into something that may not be replaced
                (files added to it, say); it is left as it is and the new build is discarded.
        """
        problem = _not_replaceable(self.out) if os.path.lexists(self.out) else ""
        if problem and not self.force:
            raise OutputError(f"{self.out}: {problem} (it changed during the build, which was discarded); "
                              "choose another --out or pass --force")
        (self.path / PARTIAL_MARK).unlink()
        if not os.path.lexists(self.out) or (self.out.is_dir() and not self.out.is_symlink()
                                             and not any(self.out.iterdir())):
            os.replace(self.path, self.out)
            self.committed = True
            return
        if _exchange(self.path, self.out):
            old = self.path
        else:  # two renames; the previous out is put back if the second fails or is interrupted
            os.replace(self.out, self._old)
            try:
                os.replace(self.path, self.out)
            except BaseException:
                os.replace(self._old, self.out)
                raise
            old = self._old
        self.committed = True
        if old.is_dir() and not old.is_symlink():
            shutil.rmtree(old, ignore_errors=True)
        else:
            old.unlink(missing_ok=True)


def _exchange(a: Path, b: Path) -> bool:
    """Atomically swap two paths (Linux renameat2 RENAME_EXCHANGE); False where unsupported."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    return renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0


def strict_json(value):
    """value with NaN/±inf as null and numpy scalars/arrays as Python numbers/lists (valid JSON)."""
    if isinstance(value, dict):
        return {str(k): strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict_json(v) for v in value]
    if isinstance(value, np.ndarray):
        return strict_json(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_json(path: Path, value) -> None:
    """Write strict JSON (no NaN / Infinity, which strict parsers reject), indented."""
    Path(path).write_text(json.dumps(strict_json(value), indent=2, allow_nan=False))
