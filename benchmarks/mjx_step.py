"""MJX timing of one built scene (run by bench_assets.py --mjx in its own environment with
mujoco-mjx and jax): `python mjx_step.py SCENE.xml` prints one JSON line."""

import json
import sys
import time

import jax
import mujoco
import numpy as np
from mujoco import mjx

STEPS = 500  # 1 s at the scene's 2 ms timestep


def main() -> None:
    path = sys.argv[1]
    t = time.perf_counter()
    model = mujoco.MjModel.from_xml_path(path)
    data = mujoco.MjData(model)
    mx, dx = mjx.put_model(model), mjx.put_data(model, data)
    put = time.perf_counter() - t
    step = jax.jit(mjx.step)
    t = time.perf_counter()
    dx = step(mx, dx)
    jax.block_until_ready(dx.qpos)
    compile_s = time.perf_counter() - t
    start = np.asarray(dx.qpos)
    t = time.perf_counter()
    for _ in range(STEPS - 1):
        dx = step(mx, dx)
    jax.block_until_ready(dx.qpos)
    rate = (STEPS - 1) / (time.perf_counter() - t)
    end = np.asarray(dx.qpos)
    drift = [float(np.linalg.norm(end[a:a + 3] - start[a:a + 3])) for a in range(0, model.nq, 7)]
    print(json.dumps({"scene": path, "put_model_s": put, "compile_s": compile_s, "steps_per_s": rate,
                      "max_drift_mm_1s": 1000 * max(drift, default=0.0), "mjx": mujoco.__version__}))


if __name__ == "__main__":
    main()
