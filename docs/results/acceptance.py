"""
Issue 16's acceptance, entry by entry: every AG-DQN entry of the remedies, glimpses and ablations studies with
finished 20k-step runs, against DRQN at its zoo config (the orthogonal init, 5 seeds: docs/results/init and its
extra seeds), on the four measured criteria:

1. success: P(entry > DRQN) over seed pairs of the final success rate at least 0.5;
2. forward into an obstacle over the ``failures`` runs' 100 episodes each, pooled: no higher than DRQN's;
3. the placement moves with the image: in every run the most mobile glimpse's position varies by at least g/2 px
   across episodes at the same step (``widest_spread_px``; the mean over glimpses and axes is lower);
4. a glimpse covers the obstacle ahead on at least 80% of the steps where flying forward would collide, in every run.

An entry meets a criterion only with at least 3 finished seeds. Fixed glimpses (no Emission Network, the whole-frame
entries, the tiles) cannot meet 3 by construction. The cost criterion (0.5x DRQN's MACs at 227 px) is
``benchmarks/policy_cost.py``'s and is not repeated here.

A second table asks whether criteria 3 and 4 go with flying well: over every run of a moving-glimpse entry with a
``failures`` run, the rank correlation of its glimpse usage with its success and forward-into-obstacle shares, across
all runs (entries differ) and within entries (each measure minus its entry's mean: seeds of one config), with a
permutation p-value (values shuffled among the runs, within each entry for the second).

    python docs/results/acceptance.py > docs/results/acceptance.md
"""

import csv
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.stats import rankdata

RESULTS = Path(__file__).resolve().parent
sys.path.insert(0, str(RESULTS.parents[1]))
from sb3_agdqn.experiments.stats import probability_of_improvement, stratified_bootstrap_ci  # noqa: E402

STUDIES = ("remedies", "glimpses", "ablations")
# ablations' `agdqn` repeats the default network, remedies' `saliency_centre`.
REPEATS = {("ablations", "agdqn")}
STEPS = 20000
MIN_SEEDS = 3
# DRQN's five seeds: (folder of its runs, their entry, the folder of its failures runs, the entry name they use).
# Seeds 0-2 are the recipe study's `ortho` runs, copied into the init study as `drqn_ortho`.
DRQN_PARTS = (("init", "drqn_ortho", "recipe", "ortho"),
              ("init/extra_seeds", "drqn_ortho", "init/extra_seeds", "drqn_ortho"))


@dataclass
class Entry:
    """One entry's per-seed finals and, where a ``failures`` run exists, each run's episode ends and glimpse usage."""

    name: str
    shape: str
    glimpse_size: int
    moving: bool
    finals: dict[int, float]
    label: str = ""
    outcomes: dict[int, dict] = field(default_factory=dict)
    usage: dict[int, dict] = field(default_factory=dict)


def last_rows(runs: Path) -> dict[str, dict[str, str]]:
    """Per run folder (``seed_K``) under ``runs`` the last row of its ``curve.csv``."""
    out = {}
    for curve in sorted(runs.glob("seed_*/curve.csv")):
        rows = list(csv.DictReader(curve.open()))
        if rows:
            out[curve.parent.name] = rows[-1]
    return out


def finals(runs: Path) -> dict[int, float]:
    """Per seed the success rate of the last evaluation, for the runs that reached :data:`STEPS`."""
    return {int(name.split("_")[1]): float(row["success_rate"])
            for name, row in last_rows(runs).items() if int(row["timesteps"]) >= STEPS}


def read_failures(folder: Path) -> tuple[dict[str, dict], dict[str, dict]]:
    """Per run (``<entry>/seed_K``) the episode ends and the glimpse usage, from every failures.json in ``folder``
    or one level down in a ``*failures*`` folder."""
    outcomes: dict[str, dict] = {}
    usage: dict[str, dict] = {}
    for path in sorted(folder.glob("failures.json")) + sorted(folder.glob("*failures*/failures.json")):
        data = json.loads(path.read_text())
        outcomes.update(data.get("runs", {}))
        usage.update(data.get("glimpses", {}))
    return outcomes, usage


def failures(folder: Path, entry: str, alias: str | None = None) -> tuple[dict[int, dict], dict[int, dict]]:
    """Per seed the episode ends and glimpse usage of ``entry`` (named ``alias`` in the files) in ``folder``."""
    prefix = f"{alias or entry}/seed_"
    outcomes, usage = read_failures(folder)
    return ({int(k[len(prefix):]): v for k, v in outcomes.items() if k.startswith(prefix)},
            {int(k[len(prefix):]): v for k, v in usage.items() if k.startswith(prefix)})


def study_entries(root: Path, study: str) -> list[Entry]:
    """The AG-DQN entries of a study's ``summary.json`` with their runs' finals and failures (none without one)."""
    if not (root / study / "summary.json").exists():
        return []
    summary = json.loads((root / study / "summary.json").read_text())
    out = []
    for name, spec in summary["algorithms"].items():
        if spec.get("policy") != "AGDQNPolicy" or (study, name) in REPEATS:
            continue
        kwargs = spec["hyperparams"].get("policy_kwargs", {})
        moving = (kwargs.get("glimpse_kwargs") or {}).get("use_emission", True) is not False
        size = int(kwargs["glimpse_size"])
        entry = Entry(f"{study}/{name}", f"{kwargs['n_glimpses']} x {size} px", size, moving,
                      finals(root / study / "runs" / name), spec.get("label", ""))
        entry.outcomes, entry.usage = failures(root / study, name)
        out.append(entry)
    return out


def drqn(root: Path) -> Entry:
    """DRQN at its zoo config over its five seeds."""
    entry = Entry("DRQN (zoo config, orthogonal init)", "whole frame", 0, False, {})
    for folder, name, failures_folder, alias in DRQN_PARTS:
        entry.finals.update(finals(root / folder / "runs" / name))
        outcomes, _ = failures(root / failures_folder, name, alias)
        entry.outcomes.update(outcomes)
    return entry


def forward_share(entry: Entry) -> float | None:
    """Forward into an obstacle, pooled over the entry's failures runs (``None`` without any)."""
    total = sum(sum(run.values()) for run in entry.outcomes.values())
    return None if not total else sum(run["forward_into_obstacle"] for run in entry.outcomes.values()) / total


def span(values: list[float], scale: float = 1.0, digits: int = 1) -> str:
    """``low-high`` of the runs' values (``-`` without any; older ``failures`` runs did not measure everything)."""
    if not values:
        return "-"
    low, high = scale * min(values), scale * max(values)
    return f"{low:.{digits}f}" if round(low, digits) == round(high, digits) else f"{low:.{digits}f}-{high:.{digits}f}"


def row(entry: Entry, reference: Entry) -> tuple[list[str], list[bool]]:
    """The table cells of one entry and which of the four criteria it meets."""
    scores = np.array(list(entry.finals.values()))
    low, high = stratified_bootstrap_ci(scores)
    p_drqn = probability_of_improvement(scores, list(reference.finals.values()))
    forward, forward_drqn = forward_share(entry), forward_share(reference)
    widest = [u["widest_spread_px"] for u in entry.usage.values() if "widest_spread_px" in u]
    covered = [u["covers_obstacle_ahead"] for u in entry.usage.values() if "covers_obstacle_ahead" in u]
    seeds = len(entry.finals)  # a criterion "in every run" needs a measure of every run
    met = [
        p_drqn >= 0.5,
        forward is not None and forward_drqn is not None and forward <= forward_drqn,
        entry.moving and len(widest) == seeds and min(widest) >= entry.glimpse_size / 2,
        len(covered) == seeds and min(covered) >= 0.8,
    ]
    met = [m and seeds >= MIN_SEEDS for m in met]  # fewer seeds meet nothing yet, whatever their runs show
    spread = "fixed" if not entry.moving else (
        f"{span(widest)} (g/2 = {entry.glimpse_size / 2:g})" if widest else "not measured")
    cells = [
        f"{entry.name} ({entry.label})" if entry.label else entry.name, entry.shape, str(len(scores)),
        f"{scores.mean():.3f} [{low:.3f}, {high:.3f}]", f"{p_drqn:.2f}",
        "-" if forward is None else f"{100 * forward:.0f}%",
        spread,
        span(covered, 100, 0) + ("%" if covered else ""),
        "".join("x" if m else "." for m in met),
    ]
    return cells, met


def permutation_p(x: np.ndarray, y: np.ndarray, groups: np.ndarray, n: int = 5000, seed: int = 0) -> float:
    """Two-sided p-value of Pearson's r(x, y) when ``x`` is shuffled within each group (one group: plain shuffle)."""
    rng = np.random.default_rng(seed)
    observed = abs(np.corrcoef(x, y)[0, 1])
    members = [np.flatnonzero(groups == g) for g in np.unique(groups)]
    hits = 0
    for _ in range(n):
        shuffled = x.copy()
        for index in members:
            shuffled[index] = x[rng.permutation(index)]
        hits += abs(np.corrcoef(shuffled, y)[0, 1]) >= observed - 1e-12
    return (hits + 1) / (n + 1)


def ranks(values: np.ndarray) -> np.ndarray:
    """Average ranks from 0 (ties share), for Spearman's correlation as Pearson's on ranks."""
    return rankdata(values) - 1.0


def print_usage_against_flight(entries: list[Entry]) -> None:
    """Does a glimpse usage measure go with success and with forward into an obstacle, run by run?"""
    runs = [(e.name, u, e.outcomes[seed]) for e in entries if e.moving for seed, u in e.usage.items()
            if seed in e.outcomes]
    if len(runs) < 4:
        return
    names = np.array([name for name, _, _ in runs])
    flight = {kind: np.array([o[kind] / sum(o.values()) for _, _, o in runs]) for kind in ("success",
                                                                                         "forward_into_obstacle")}
    print("\n## Glimpse usage against flight, run by run\n")
    print("| usage measure | runs (entries) | against | Spearman's rho across runs [p] | within entries: r [p] |")
    print("| --- | ---: | --- | --- | --- |")
    for measure in ("spread_px", "widest_spread_px", "covers_obstacle_ahead", "centre_seen"):
        keep = np.array([measure in u for _, u, _ in runs])
        x = np.array([u.get(measure, np.nan) for _, u, _ in runs])[keep]
        groups = names[keep]
        for kind, values in flight.items():
            y = values[keep]
            if len(x) < 4 or np.ptp(x) == 0 or np.ptp(y) == 0:
                continue  # no order to correlate
            across = np.corrcoef(ranks(x), ranks(y))[0, 1]
            p_across = permutation_p(ranks(x), ranks(y), np.zeros(len(x)))
            centred = [v - np.array([v[groups == g].mean() for g in groups]) for v in (x, y)]
            r_within = np.corrcoef(*centred)[0, 1]
            p_within = permutation_p(*centred, groups)
            print(f"| {measure} | {keep.sum()} ({len(set(groups))}) | {kind.replace('_', ' ')} | {across:+.2f} "
                  f"[{p_across:.3f}] | {r_within:+.2f} [{p_within:.3f}] |")


def main(root: Path = RESULTS) -> None:
    reference = drqn(root)
    entries = [e for study in STUDIES for e in study_entries(root, study) if e.finals]
    rows = sorted((row(e, reference) for e in entries), key=lambda r: -float(r[0][3].split()[0]))
    drqn_scores = np.array(list(reference.finals.values()))
    low, high = stratified_bootstrap_ci(drqn_scores)
    print("# Issue 16's acceptance, entry by entry\n")
    print("Generated by `python docs/results/acceptance.py > docs/results/acceptance.md` from the committed runs and "
          "`failures` files; the criteria and their exact reading are in the script's docstring. `met` marks the "
          "four criteria in order (success P(> DRQN) >= 0.5; forward into an obstacle <= DRQN's; widest spread >= "
          "g/2 in every run; obstacle ahead covered >= 80% in every run), each only with 3 or more seeds: `x` met, `.` "
          "not.\n")
    print(f"Reference: {reference.name}, {len(drqn_scores)} seeds, final success {drqn_scores.mean():.3f} "
          f"[{low:.3f}, {high:.3f}], forward into an obstacle {100 * (forward_share(reference) or 0):.0f}% over "
          f"{len(reference.outcomes)} runs of 100 episodes.\n")
    print("| entry | glimpses | seeds | success, mean [95% CI] | P(> DRQN) | forward into an obstacle | widest spread "
          "(px) | obstacle ahead covered | met |")
    print("| --- | --- | ---: | --- | ---: | ---: | --- | --- | --- |")
    for cells, _ in rows:
        print("| " + " | ".join(cells) + " |")
    counts = np.array([met for _, met in rows]).sum(axis=0)
    every = [cells[0] for cells, met in rows if all(met)]
    print("\n`not measured`: the entry's `failures` runs predate the widest-spread measure (commit c283c76), so its "
          "spread criterion counts as not met.")
    print(f"\n{len(rows)} entries. Meeting each criterion: success {counts[0]}, forward into an obstacle {counts[1]}, "
          f"spread {counts[2]}, obstacle ahead covered {counts[3]}; all four: {', '.join(every) or 'none'}.")
    print_usage_against_flight(entries)


if __name__ == "__main__":
    main()
