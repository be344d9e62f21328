"""Evaluation outputs: results.json, results.csv, table.md (shaped like the paper's Table 1), plots."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from real2sim.eval.metrics import OCCLUSION_BINS, bin_name, summarise
from real2sim.outdir import write_json

PAPER_REFERENCE = {  # the paper's figures on HB, 1 view (README "Scoring reconstructions")
    "RecGen (paper, HB)": {"cd_norm": 0.032, "add_sb": 0.049, "add_sb@0.1": 0.950, "add_sb@0.05": 0.738,
                           "dre@0.05": 0.515},
    "SAM 3D (paper, HB)": {"cd_norm": 0.033, "add_sb": 0.062, "add_sb@0.1": 0.924, "add_sb@0.05": 0.546,
                           "dre@0.05": 0.346},
}
COLUMNS = ("cd_norm", "add_sb", "add_sb@0.1", "add_sb@0.05", "dre@0.05")
LOWER_IS_BETTER = ("cd_norm", "add_sb")
LABELS = {"cd_norm": "CD_norm", "add_sb": "ADD-SB", "add_sb@0.1": "ADD-SB@0.1", "add_sb@0.05": "ADD-SB@0.05",
          "dre@0.05": "DRE@0.05"}
PAPER_PARTS = {"RecGen (paper, ArtVIP parts, 1 view)": {"cd_norm": 0.026, "add_sb": 0.034, "add_sb@0.1": 0.964,
                                                        "add_sb@0.05": 0.840, "dre@0.05": 0.244}}


def assemble(config, samples: list[dict], excluded: dict) -> dict:
    methods = list(dict.fromkeys(s["method"] for s in samples))
    summary = {m: summarise([s for s in samples if s["method"] == m]) for m in methods}
    bins = {m: {bin_name(lo, hi): summarise([s for s in samples if s["method"] == m and s["bin"] == bin_name(lo, hi)])
                for lo, hi in OCCLUSION_BINS} for m in methods}
    objects = sorted({s["object"] for s in samples})
    per_object = {m: {o: summarise([s for s in samples if s["method"] == m and s["object"] == o]) for o in objects}
                  for m in methods}
    parts = {m: summarise([s for s in samples if s["method"] == m and s.get("part")]) for m in methods}
    return {
        "reconstructor": config.reconstructor,
        "dataset": str(config.dataset),
        "views": sorted(set(config.views)),
        "builds": {"reconstructor": "builds/<scene>/<im ids>/", "baselines": "baselines/<method>/<scene>/<im ids>/"},
        "excluded": excluded,
        "summary": summary,
        "bins": bins,
        "per_object": per_object,
        "parts": {m: row for m, row in parts.items() if row["n"]},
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
        lines.append(f"| {method} | {row['n']} ({row['failed']}) | "
                     + " | ".join(_fmt(row[c], c) for c in COLUMNS) + " |")
    for method, row in PAPER_REFERENCE.items():
        lines.append(f"| *{method}* | – | " + " | ".join(_fmt(row[c], c) for c in COLUMNS) + " |")
    lines += ["", "ADD-SB@0.1 by occlusion bin (n):", "",
              "| method | " + " | ".join(bin_name(lo, hi) for lo, hi in OCCLUSION_BINS) + " |",
              "|" + "---|" * (len(OCCLUSION_BINS) + 1)]
    for method, bins in results["bins"].items():
        cells = [f"{_fmt(b['add_sb@0.1'], '@')} ({b['n']})" for b in bins.values()]
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    lines += versus_baseline_lines(results)
    ex = results["excluded"]
    lines += ["", f"Excluded instances: {ex['occluded_70_or_more']} occluded ≥ 70%, "
              f"{ex['out_of_image']} outside the image. "
              "A failed build scores 1.0 (one diameter) in CD_norm, ADD-SB and DRE and misses every threshold."]
    return "\n".join(lines) + "\n"


def behind_baseline(results: dict, method: str, baseline: str) -> tuple[int, list[str]]:
    """Where `method` scores worse than `baseline`, over all samples and occlusion bin by bin, metric by
    metric (bins that either leaves empty are skipped). Returns (cells compared, the cells where it is
    behind)."""
    compared, behind = 0, []
    rows = {"all": results["summary"][method], **results["bins"][method]}
    for name, row in rows.items():
        other = results["summary"][baseline] if name == "all" else results["bins"][baseline][name]
        if not row["n"] or not other["n"]:
            continue
        for column in COLUMNS:
            mine, theirs = row[column], other[column]
            compared += 1
            if _fmt(mine, column) == _fmt(theirs, column):  # level as printed
                continue
            worse = mine > theirs if column in LOWER_IS_BETTER else mine < theirs
            if worse:
                behind.append(f"{name} {LABELS[column]} {_fmt(mine, column)} vs {_fmt(theirs, column)}")
    return compared, behind


def versus_baseline_lines(results: dict, baseline: str = "naive") -> list[str]:
    """One line per method that has a `baseline` counterpart with the same views and scoring (the
    estimate, as written, 2 views fused, each 2-view pose selection): is it ahead of or level with
    it over all samples and in every bin, on every metric?"""
    lines = []
    for method in results["bins"]:
        head, *rest = method.split(" · ")
        counterpart = " · ".join([baseline, *rest])
        if head in (baseline, "oracle") or counterpart not in results["bins"]:
            continue
        theirs = results["summary"][counterpart]
        if theirs["n"] and theirs["failed"] == theirs["n"]:  # nothing to be ahead of (--builds without them)
            lines.append(f"- {method} against {counterpart}: not compared, every {counterpart} build failed "
                         "or is missing")
            continue
        compared, behind = behind_baseline(results, method, counterpart)
        verdict = ("ahead or level in all " if not behind else f"behind in {len(behind)} of ") + \
            f"{compared} (bin, metric) cells, all samples included" + (": " + "; ".join(behind) if behind else "")
        lines.append(f"- {method} against {counterpart}: {verdict}")
    if not lines:
        return []
    return ["", f"Against {baseline}, over all samples and by occlusion bin, metric by metric:", "", *lines]


def by_bin_table(results: dict) -> str:
    """Every metric of every method in every occlusion bin that holds a sample (for table.md)."""
    lines = ["", "Every metric by occlusion bin:", "",
             "| method | occlusion | n | CD_norm ↓ | ADD-SB ↓ | ADD-SB@0.1 ↑ | ADD-SB@0.05 ↑ | DRE@0.05 ↑ |",
             "|" + "---|" * 8]
    for method, bins in results["bins"].items():
        for name, row in bins.items():
            if row["n"]:
                lines.append(f"| {method} | {name} | {row['n']} | " + " | ".join(_fmt(row[c], c) for c in COLUMNS)
                             + " |")
    return "\n".join(lines) + "\n"


def _plotted_methods(results: dict) -> list[str]:
    """Methods worth a bar: 1-view methods, the fused 2-view builds and cross-view selection."""
    return [m for m in results["summary"] if "·" not in m or m.endswith(("fused", "cross-view align"))
            or m == "oracle · 2 views"]


def _grouped_bars(ax, groups: list[str], methods: list[str], value) -> None:
    import numpy as np

    width = 0.8 / max(1, len(methods))
    x = np.arange(len(groups))
    for k, method in enumerate(methods):
        ax.bar(x + k * width, [value(method, g) for g in groups], width, label=method)
    ax.set_xticks(x + width * (len(methods) - 1) / 2, groups)


def plot_bins(results: dict, path: Path) -> None:
    """ADD-SB@0.1 and CD_norm per occlusion bin, one bar per method (empty bins are blank)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = [bin_name(lo, hi) for lo, hi in OCCLUSION_BINS]
    methods = _plotted_methods(results)
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.5))

    def cell(metric):
        return lambda m, b: (results["bins"][m][b][metric] or 0.0) if results["bins"][m][b]["n"] else 0.0

    _grouped_bars(axes[0], labels, methods, cell("add_sb@0.1"))
    _grouped_bars(axes[1], labels, methods, cell("cd_norm"))
    counts = ", ".join(f"{b}: {results['bins'][methods[0]][b]['n']}" for b in labels) if methods else ""
    axes[0].set(title="ADD-SB@0.1 by occlusion (higher is better)", xlabel=f"occlusion (samples {counts})",
                ylabel="fraction", ylim=(0, 1.05))
    axes[1].set(title="CD_norm by occlusion (lower is better)", xlabel="occlusion", ylabel="CD / diameter")
    axes[1].legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_objects(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = [m for m in _plotted_methods(results) if not m.startswith("oracle")]
    methods += [m for m in results["summary"] if m.endswith("best hypothesis") and "2 views" not in m]
    objects = sorted({o for m in methods for o, r in results["per_object"][m].items() if r["n"]})
    fig, ax = plt.subplots(figsize=(min(16, max(7, 0.9 * len(objects))), 4.5))
    _grouped_bars(ax, objects, methods, lambda m, o: results["per_object"][m].get(o, {}).get("add_sb") or 0.0)
    ax.tick_params(axis="x", rotation=40, labelsize=8)
    ax.set(title="ADD-SB per object (lower is better)", ylabel="ADD-SB / diameter")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def diagnosis_summary(rows: list[dict]) -> dict:
    """Per view count and object: how the selected hypothesis compares with the best one kept.

    Returns:
        {"1 view" | "2 views": {object: {n, chosen_add_sb, best_add_sb, chosen_is_best, chosen, best}}},
        where chosen / best count hypothesis names over the instances.
    """
    instances: dict[tuple, list[dict]] = {}
    for r in rows:
        instances.setdefault((r["views"], r["scene"], tuple(r["im_ids"]), r["key"]), []).append(r)
    out: dict[str, dict] = {}
    for (views, *_), hyps in instances.items():
        chosen = [h for h in hyps if h["selected"]]
        if not chosen:
            continue
        best = min(hyps, key=lambda h: h["add_sb"])
        cell = out.setdefault("1 view" if views == 1 else f"{views} views", {}).setdefault(
            hyps[0]["object"], {"n": 0, "chosen_add_sb": 0.0, "best_add_sb": 0.0, "chosen_is_best": 0,
                                "chosen": {}, "best": {}})
        cell["n"] += 1
        cell["chosen_add_sb"] += chosen[0]["add_sb"]
        cell["best_add_sb"] += best["add_sb"]
        cell["chosen_is_best"] += int(best["add_sb"] >= chosen[0]["add_sb"] - 1e-9)
        cell["chosen"][chosen[0]["hypothesis"]] = cell["chosen"].get(chosen[0]["hypothesis"], 0) + 1
        cell["best"][best["hypothesis"]] = cell["best"].get(best["hypothesis"], 0) + 1
    for per_object in out.values():
        for cell in per_object.values():
            cell["chosen_add_sb"] /= cell["n"]
            cell["best_add_sb"] /= cell["n"]
    return out


def diagnosis_table(summary: dict) -> str:
    """Markdown: per object, the chosen hypothesis's mean ADD-SB beside the best kept one's."""
    if not summary:
        return ""
    lines = ["", "Hypothesis choice (estimated pose; hypotheses.csv has every hypothesis's score and error):", "",
             "| views | object | n | ADD-SB chosen | ADD-SB best kept | chosen = best | chosen | best |",
             "|" + "---|" * 8]

    def names(counts):
        return ", ".join(f"{k} {v}" for k, v in sorted(counts.items(), key=lambda kv: -kv[1]))

    for views, per_object in summary.items():
        for obj, c in sorted(per_object.items()):
            lines.append(f"| {views} | {obj} | {c['n']} | {c['chosen_add_sb']:.3f} | {c['best_add_sb']:.3f} | "
                         f"{c['chosen_is_best']}/{c['n']} | {names(c['chosen'])} | {names(c['best'])} |")
    return "\n".join(lines) + "\n"


def joint_summary(rows: list[dict]) -> dict:
    """Over the scored joints: type accuracy, medians of the errors among the correctly typed (axis
    [deg], hinge pivot [cm], range and value: hinges [deg], slides [cm]) and the sweep checks' pass rates."""
    if not rows:
        return {"n": 0}
    typed = [r for r in rows if r["type_correct"]]

    def median(key, kind=None):
        values = [r[key] for r in typed if key in r and (kind is None or r["type_truth"] == kind)]
        return float(np.median(values)) if values else None

    swept = [r for r in rows if "collision_free" in r]
    return {"n": len(rows), "type_accuracy": len(typed) / len(rows), "axis_deg": median("axis_deg"),
            "pivot_cm": median("pivot_cm"), "hinge_range_deg": median("range_error", "hinge"),
            "slide_range_cm": median("range_error", "slide"), "hinge_value_deg": median("value_error", "hinge"),
            "slide_value_cm": median("value_error", "slide"),
            "collision_free": float(np.mean([r["collision_free"] for r in swept])) if swept else None,
            "root_stable": float(np.mean([r["root_stable"] for r in swept])) if swept else None}


def joint_table(results: dict) -> str:
    lines = []
    if results.get("parts"):
        lines += ["", "Parts only (the articulated objects' moving parts, scored as objects):", "",
                  "| method | n (failed) | CD_norm ↓ | ADD-SB ↓ | ADD-SB@0.1 ↑ | ADD-SB@0.05 ↑ | DRE@0.05 ↑ |",
                  "|" + "---|" * 7]
        for method, row in results["parts"].items():
            lines.append(f"| {method} | {row['n']} ({row['failed']}) | "
                         + " | ".join(_fmt(row[c], c) for c in COLUMNS) + " |")
        for method, row in PAPER_PARTS.items():
            lines.append(f"| *{method}* | – | " + " | ".join(_fmt(row[c], c) for c in COLUMNS) + " |")
    j = results.get("joints", {})
    if j.get("n"):
        def num(v, unit=""):
            return "–" if v is None else f"{v:.2f}{unit}"

        lines += ["", "Joints (joints.csv; medians over the correctly typed):", "",
                  "| n | type accuracy | axis error | hinge pivot | hinge range / value | slide range / value "
                  "| sweep free of parent | root steady |", "|" + "---|" * 8,
                  f"| {j['n']} | {100 * j['type_accuracy']:.1f}% | {num(j['axis_deg'], '°')} | "
                  f"{num(j['pivot_cm'], ' cm')} | "
                  f"{num(j['hinge_range_deg'], '°')} / {num(j['hinge_value_deg'], '°')} | "
                  f"{num(j['slide_range_cm'], ' cm')} / {num(j['slide_value_cm'], ' cm')} | "
                  f"{_fmt(j['collision_free'], '@')} | {_fmt(j['root_stable'], '@')} |"]
    return "\n".join(lines) + ("\n" if lines else "")


def write_all(results: dict, out: Path, diagnosis: list[dict] | None = None,
              joints: list[dict] | None = None) -> None:
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "results.json", results)  # strict JSON: an empty bin's NaN is null
    fields = ["scene", "views", "im_ids", "key", "obj_id", "object", "method", "occlusion", "bin", "failed",
              "add_sb", "cd_norm", "dre", "diameter_gt", "diameter_pred", "adds_gt_to_pred", "error"]
    with open(out / "results.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
        writer.writeheader()
        for s in results["samples"]:
            writer.writerow({**s, "im_ids": " ".join(map(str, s["im_ids"]))})
    (out / "hypotheses.csv").unlink(missing_ok=True)  # never one left from an earlier run
    if diagnosis:
        hyp_fields = ["scene", "views", "im_ids", "key", "object", "occlusion", "hypothesis", "selected", "score",
                      "alignment", "free_space_violation", "outline_violation", "add_sb", "cd_norm", "dre"]
        with open(out / "hypotheses.csv", "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=hyp_fields, extrasaction="ignore")
            writer.writeheader()
            for row in diagnosis:
                writer.writerow({**row, "im_ids": " ".join(map(str, row["im_ids"]))})
    (out / "joints.csv").unlink(missing_ok=True)
    if joints:
        joint_fields = ["scene", "views", "im_ids", "key", "object", "type_truth", "type", "kind", "confidence",
                        "type_correct", "axis_deg", "pivot_cm", "range_error", "value_error", "worst_penetration",
                        "collision_free", "root_stable"]
        with open(out / "joints.csv", "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=joint_fields, extrasaction="ignore")
            writer.writeheader()
            for row in joints:
                writer.writerow({**row, "im_ids": " ".join(map(str, row["im_ids"]))})
    table = markdown_table(results, f"{Path(results['dataset']).name}: {results['reconstructor']}")
    (out / "table.md").write_text(table + by_bin_table(results) + joint_table(results)
                                  + diagnosis_table(results.get("diagnosis", {})))
    plot_bins(results, out / "occlusion_bins.png")
    plot_objects(results, out / "per_object.png")
