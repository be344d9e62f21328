"""Evaluation outputs: results.json, results.csv, table.md (shaped like the paper's Table 1), plots."""

from __future__ import annotations

import csv
import json
from pathlib import Path

from real2sim.eval.metrics import OCCLUSION_BINS, bin_name, summarise

PAPER_REFERENCE = {  # DESIGN §9: HB, 1 view
    "RecGen (paper, HB)": {"cd_norm": 0.032, "add_sb": 0.049, "add_sb@0.1": 0.950, "add_sb@0.05": 0.738, "dre@0.05": 0.515},
    "SAM 3D (paper, HB)": {"cd_norm": 0.033, "add_sb": 0.062, "add_sb@0.1": 0.924, "add_sb@0.05": 0.546, "dre@0.05": 0.346},
}
COLUMNS = ("cd_norm", "add_sb", "add_sb@0.1", "add_sb@0.05", "dre@0.05")


def assemble(config, samples: list[dict], excluded: dict) -> dict:
    methods = list(dict.fromkeys(s["method"] for s in samples))
    summary = {m: summarise([s for s in samples if s["method"] == m]) for m in methods}
    bins = {m: {bin_name(lo, hi): summarise([s for s in samples if s["method"] == m and s["bin"] == bin_name(lo, hi)])
                for lo, hi in OCCLUSION_BINS} for m in methods}
    objects = sorted({s["object"] for s in samples})
    per_object = {m: {o: summarise([s for s in samples if s["method"] == m and s["object"] == o]) for o in objects}
                  for m in methods}
    return {
        "reconstructor": config.reconstructor,
        "dataset": str(config.dataset),
        "views": sorted(set(config.views)),
        "builds": {"reconstructor": "builds/<scene>/<im ids>/", "baselines": "baselines/<method>/<scene>/<im ids>/"},
        "excluded": excluded,
        "summary": summary,
        "bins": bins,
        "per_object": per_object,
        "samples": samples,
    }


def _fmt(value, column: str) -> str:
    if value is None:
        return "–"
    return f"{100 * value:.1f}%" if "@" in column else f"{value:.3f}"


def markdown_table(results: dict, title: str | None = None) -> str:
    lines = []
    if title:
        lines += [f"**{title}**", ""]
    head = "| method | n (failed) | CD_norm ↓ | ADD-SB ↓ | ADD-SB@0.1 ↑ | ADD-SB@0.05 ↑ | DRE@0.05 ↑ |"
    lines += [head, "|" + "---|" * 7]
    for method, row in results["summary"].items():
        lines.append(f"| {method} | {row['n']} ({row['failed']}) | " + " | ".join(_fmt(row[c], c) for c in COLUMNS) + " |")
    for method, row in PAPER_REFERENCE.items():
        lines.append(f"| *{method}* | – | " + " | ".join(_fmt(row[c], c) for c in COLUMNS) + " |")
    lines += ["", "ADD-SB@0.1 by occlusion bin (n):", "",
              "| method | " + " | ".join(bin_name(lo, hi) for lo, hi in OCCLUSION_BINS) + " |",
              "|" + "---|" * (len(OCCLUSION_BINS) + 1)]
    for method, bins in results["bins"].items():
        cells = [f"{_fmt(b['add_sb@0.1'], '@')} ({b['n']})" for b in bins.values()]
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    ex = results["excluded"]
    lines += ["", f"Excluded instances: {ex['occluded_70_or_more']} occluded ≥ 70%, {ex['out_of_image']} outside the image. "
              "A failed build scores 1.0 (one diameter) in CD_norm, ADD-SB and DRE and misses every threshold."]
    return "\n".join(lines) + "\n"


def plot_bins(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = [bin_name(lo, hi) for lo, hi in OCCLUSION_BINS]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    for method, bins in results["bins"].items():
        axes[0].plot(labels, [b["add_sb@0.1"] if b["n"] else float("nan") for b in bins.values()], marker="o", label=method)
        axes[1].plot(labels, [b["cd_norm"] if b["n"] else float("nan") for b in bins.values()], marker="o", label=method)
    axes[0].set(title="ADD-SB@0.1 by occlusion", xlabel="occlusion", ylabel="fraction", ylim=(0, 1.02))
    axes[1].set(title="CD_norm by occlusion", xlabel="occlusion", ylabel="CD / diameter")
    axes[1].legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_objects(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    methods = [m for m in results["per_object"] if "·" not in m or m.endswith("fused")]
    objects = sorted({o for m in methods for o, r in results["per_object"][m].items() if r["n"]})
    width = 0.8 / max(1, len(methods))
    fig, ax = plt.subplots(figsize=(max(6, 0.7 * len(objects) * max(1, len(methods)) / 2), 4.2))
    x = np.arange(len(objects))
    for k, method in enumerate(methods):
        vals = [results["per_object"][method].get(o, {}).get("add_sb") or 0 for o in objects]
        ax.bar(x + k * width, vals, width, label=method)
    ax.set_xticks(x + width * (len(methods) - 1) / 2, objects, rotation=40, ha="right", fontsize=8)
    ax.set(title="ADD-SB per object (lower is better)", ylabel="ADD-SB / diameter")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_all(results: dict, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(results, indent=2))
    fields = ["scene", "views", "im_ids", "key", "obj_id", "object", "method", "occlusion", "bin", "failed",
              "add_sb", "cd_norm", "dre", "diameter_gt", "diameter_pred", "adds_gt_to_pred", "error"]
    with open(out / "results.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
        writer.writeheader()
        for s in results["samples"]:
            writer.writerow({**s, "im_ids": " ".join(map(str, s["im_ids"]))})
    (out / "table.md").write_text(markdown_table(results, f"{Path(results['dataset']).name}: {results['reconstructor']}"))
    plot_bins(results, out / "occlusion_bins.png")
    plot_objects(results, out / "per_object.png")
