"""
Table 2 and Fig. 7 of the paper at CPU scale, from the glimpses study's ``summary.json`` (written by ``report``).

Prints one Markdown row per Table 2 setting that has finished runs (glimpses x side, coverage, final success mean
[95% CI] over seeds, per seed, training time) and draws ``table2.png``: final success against coverage, one line
per glimpse side, as the paper's Fig. 7 (which setting is best; at equal coverage, do larger glimpses beat more
glimpses?). Settings without runs are left out and named.

    python docs/results/glimpses/table2.py docs/results/glimpses
"""

import argparse
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

ROOT = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT))
from sb3_agdqn.experiments.studies import glimpse_settings  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("study", type=Path, help="the glimpses study folder (with summary.json)")
    args = parser.parse_args()
    summary = json.loads((args.study / "summary.json").read_text())
    size = int(summary["meta"]["env_kwargs"].get("image_size", 64))
    rows, missing = [], []
    for setting in glimpse_settings(size):
        entry = summary["algorithms"].get(f"setting{setting['setting']}")
        if entry is None or not entry.get("n_finished"):
            missing.append(setting["setting"])
            continue
        success = entry["final"]["success_rate"]
        rows.append((setting, success, entry))
    print("| setting | glimpses x side | coverage | success, mean [95% CI] | per seed | train time per run (s) |")
    print("| --- | --- | ---: | --- | --- | ---: |")
    for setting, success, entry in rows:
        seeds = ", ".join(f"{v:.3g}" for v in success["per_seed"])
        wall = entry.get("train_wall_s", {}).get("mean") if isinstance(entry.get("train_wall_s"), dict) else None
        print(f"| {setting['setting']} | {setting['n_glimpses']} x {setting['glimpse_size']} px | "
              f"{100 * setting['coverage']:.1f}% | {success['mean']:.2f} [{success['ci'][0]:.2f}, "
              f"{success['ci'][1]:.2f}] | {seeds} ({entry['n_finished']} seeds) | "
              f"{'-' if wall is None else f'{wall:.0f}'} |")
    if missing:
        print(f"\nNot run yet: setting(s) {', '.join(map(str, missing))}.")
    figure, axis = plt.subplots(figsize=(5, 3.5))
    for side in sorted({s["glimpse_size"] for s, _, _ in rows}):
        points = sorted((s["coverage"], v) for s, v, _ in rows if s["glimpse_size"] == side)
        xs = [100 * c for c, _ in points]
        axis.errorbar(xs, [v["mean"] for _, v in points],
                      yerr=[[v["mean"] - v["ci"][0] for _, v in points], [v["ci"][1] - v["mean"] for _, v in points]],
                      marker="o", capsize=3, label=f"{side} px glimpses")
    # The paper's three coverages on a fixed axis: two settings at the same coverage otherwise span the whole plot.
    coverages = sorted({round(100 * s["paper_coverage"]) for s in glimpse_settings(size)})
    axis.set_xticks(coverages)
    axis.set_xlim(0, coverages[-1] + 5)
    axis.set_xlabel("coverage of the frame (%)")
    axis.set_ylabel("final success rate")
    axis.set_title(f"Table 2 settings at {size} px")
    axis.legend()
    figure.tight_layout()
    figure.savefig(args.study / "table2.png", dpi=120)
    print(f"\nwrote {args.study / 'table2.png'}")


if __name__ == "__main__":
    main()
