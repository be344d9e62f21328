"""A build's scene.usda in NVIDIA Newton (its own environment: `newton[importers]` pins usd-core
below 26.9). `python newton_rest.py OUT` imports the USD, checks each body's mass against
manifest.json, simulates 3 s with XPBD on the CPU and prints one JSON line."""

import json
import sys
import time
from pathlib import Path

import newton
import numpy as np
import warp as wp

SECONDS, DT, SUBSTEPS = 3.0, 1.0 / 60.0, 10


def main() -> None:
    out = Path(sys.argv[1])
    manifest = json.loads((out / "manifest.json").read_text())
    wp.config.quiet = True
    t = time.perf_counter()
    builder = newton.ModelBuilder()
    result = builder.add_usd(str(out / "scene.usda"))
    model = builder.finalize(device="cpu")
    import_s = time.perf_counter() - t
    paths = {path.rsplit("/", 1)[-1]: index for path, index in result["path_body_map"].items()}
    masses = model.body_mass.numpy()
    mass_error = max(abs(masses[paths[o["name"]]] - o["mass"]) / o["mass"] for o in manifest["objects"])
    solver = newton.solvers.SolverXPBD(model)
    state_0, state_1, control = model.state(), model.state(), model.control()
    start = state_0.body_q.numpy().copy()
    t = time.perf_counter()
    for _ in range(int(SECONDS / DT)):
        for _ in range(SUBSTEPS):
            state_0.clear_forces()
            contacts = model.collide(state_0)
            solver.step(state_0, state_1, control, contacts, DT / SUBSTEPS)
            state_0, state_1 = state_1, state_0
    wall = time.perf_counter() - t
    end = state_0.body_q.numpy()
    drift = {name: float(np.linalg.norm(end[i, :3] - start[i, :3])) for name, i in paths.items()
             if name in {o["name"] for o in manifest["objects"]}}
    print(json.dumps({"build": str(out), "newton": newton.__version__, "bodies": len(paths),
                      "import_s": round(import_s, 2), "max_mass_rel_error": float(mass_error),
                      "sim_s_per_wall_s": round(SECONDS / wall, 3),
                      "drift_mm": {k: round(1000 * v, 2) for k, v in drift.items()}}))


if __name__ == "__main__":
    main()
