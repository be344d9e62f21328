"""JSON files read with one clear error naming the file (each caller raises its own error kind)."""

from __future__ import annotations

import json
from pathlib import Path

from real2sim.errors import Real2SimError


def read_json(path: Path, error: type[Real2SimError]) -> object:
    """The parsed file; `error` naming it when it cannot be read or parsed (deep nesting included)."""
    try:
        return json.loads(Path(path).read_text())
    except RecursionError:
        raise error(f"{path}: not readable JSON (nested too deeply)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise error(f"{path}: not readable JSON ({exc})") from None
