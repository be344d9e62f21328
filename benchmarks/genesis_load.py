"""A build's MJCF in Genesis (its own environment: `pip install torch==2.13.0 genesis-world`).
`python genesis_load.py OUT/scene.xml` builds the scene on the CPU backend, steps it 1 s and prints
one JSON line. Genesis does not follow scene.xml's <include>s: build with --mjcf-single-file."""

import json
import sys
import time

import genesis as gs
import numpy as np

STEPS = 500  # 1 s at 2 ms


def main() -> None:
    gs.init(backend=gs.cpu, logging_level="warning")
    scene = gs.Scene(show_viewer=False, sim_options=gs.options.SimOptions(dt=0.002))
    t = time.perf_counter()
    entity = scene.add_entity(gs.morphs.MJCF(file=sys.argv[1]))
    scene.build()
    build_s = time.perf_counter() - t
    start = {link.name: np.asarray(link.get_pos()).copy() for link in entity.links}
    t = time.perf_counter()
    for _ in range(STEPS):
        scene.step()
    wall = time.perf_counter() - t
    drift = {link.name: float(np.linalg.norm(np.asarray(link.get_pos()) - start[link.name])) for link in entity.links}
    print(json.dumps({"genesis": gs.__version__, "links": len(entity.links), "build_s": round(build_s, 1),
                      "sim_s_per_wall_s": round(STEPS * 0.002 / wall, 3),
                      "drift_mm": {k: round(1000 * v, 2) for k, v in drift.items() if k != "world"}}))


if __name__ == "__main__":
    main()
