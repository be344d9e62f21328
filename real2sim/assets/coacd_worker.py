"""Child-process entry point for CoACD.

Usage: `python -m real2sim.assets.coacd_worker IN.npz OUT.npz PARAMS_JSON [PARENT_PID]`.

Kept separate so that a crash inside the native library cannot take the build down.
"""

import json
import sys

import numpy as np


def main() -> None:
    src, dst, params = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
    if len(sys.argv) > 4:
        from real2sim.processes import die_with_parent

        die_with_parent(int(sys.argv[4]))
    import coacd

    coacd.set_log_level("error")
    data = np.load(src)
    parts = coacd.run_coacd(coacd.Mesh(data["vertices"], data["faces"]), **params)
    arrays: dict[str, np.ndarray] = {"count": np.array(len(parts))}
    for i, (v, f) in enumerate(parts):
        arrays[f"v{i}"] = np.asarray(v, dtype=np.float64)
        arrays[f"f{i}"] = np.asarray(f, dtype=np.int64)
    np.savez(dst, **arrays)  # type: ignore[arg-type]  # numpy's stub types **kwds like allow_pickle


if __name__ == "__main__":
    main()
