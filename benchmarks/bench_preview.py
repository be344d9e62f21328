"""Preview benchmark: a 10-object synthetic scene, time to ready and pose-streaming rate.

    python benchmarks/bench_preview.py [--out DIR]

1. `real2sim synth` one tabletop scene with 9 distractors, `real2sim build` it (geometric, cached).
2. Start `real2sim preview` as a user would (a fresh process) and time until it prints its URL,
   then until a headless Chromium shows every object name.
3. Press Play (in-process, with the browser connected) and count streamed pose updates per second.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "osmesa")
REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tests"))

from browser import Browser  # noqa: E402

from real2sim.cli import main as cli_main  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", type=Path, default=REPO / "bench_out" / "preview")
    args = parser.parse_args()
    from real2sim.synth.generate import generate
    from real2sim.synth.spec import DistractorSpec, ViewSpec, load_spec

    data, build = args.out / "data", args.out / "build"
    if not (build / "manifest.json").is_file():
        spec = load_spec(REPO / "scenes" / "tabletop.yaml")
        spec = dataclasses.replace(spec, views=ViewSpec(count=(1, 1), min_main_visible=0.6),
                                   distractors=DistractorSpec(count=(9, 9), gap=(0.0, 0.25)))
        generate(spec, data, scenes=1, seed=0, overwrite=True)
        assert cli_main(["build", str(data / "test" / "000001"), "--out", str(build)]) in (0, 1)
    import json

    names = [o["name"] for o in json.loads((build / "manifest.json").read_text())["objects"]]
    port = "8765"
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "real2sim.cli", "preview", str(build), "--port", port],
                            stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    for line in proc.stderr:
        if "ready" in line:
            break
    ready = time.perf_counter() - t0
    browser = Browser()
    browser.open(f"http://localhost:{port}")
    while True:
        text = browser.evaluate("document.body ? document.body.innerText : ''") or ""
        if all(n in text for n in names):
            break
        time.sleep(0.05)
    shown = time.perf_counter() - t0
    browser.close()
    proc.terminate()
    proc.wait(timeout=20)

    from real2sim.preview import ScenePreview

    preview = ScenePreview(build, port=8766)
    browser = Browser()
    browser.open("http://localhost:8766")
    time.sleep(3)
    preview.play()
    n0, t1 = preview.pose_updates, time.perf_counter()
    time.sleep(5)
    rate = (preview.pose_updates - n0) / (time.perf_counter() - t1)
    sim_rate = preview.data.time / (time.perf_counter() - t1)
    browser.close()
    preview.close()
    print("| objects | ready (process start → URL) | page shows every object | Play: pose updates/s "
          "| sim time / wall time |")
    print("|---|---|---|---|---|")
    print(f"| {len(names)} | {ready:.2f} s | {shown:.2f} s | {rate:.1f} | {sim_rate:.2f} |")


if __name__ == "__main__":
    main()
