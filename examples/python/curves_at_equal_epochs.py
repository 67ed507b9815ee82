"""Learning curves at equal epochs, from run folders trained with `mts3 train --curve`.

`mts3 curves` tabulates the test scores at equal training minutes; this prints them at equal
epochs instead, and each model's seconds per epoch (from metrics.csv), so that a model's cost
per epoch and what it learns per epoch can be told apart. Between two curve points the RMSE is
interpolated in log space and the NLL linearly; an epoch beyond a seed's last point is left
out for that seed. Standard library only.

    python examples/python/curves_at_equal_epochs.py "MTS3=runs/mts3-seed0,runs/mts3-seed1" \
        "GRU=runs/gru-seed0,runs/gru-seed1" --epochs 50,100,200,400,690 [--zero-based]

`--zero-based` reads curve.csv files written before epochs were numbered from 1 there.
"""
import argparse
import csv
import math
import os
import statistics


def read_curve(run, zero_based):
    with open(os.path.join(run, "curve.csv")) as f:
        rows = list(csv.DictReader(f))
    shift = 1 if zero_based else 0
    return [
        (int(r["epoch"]) + shift, float(r["test_rmse"]),
         float(r["test_nll"]) if r["test_nll"] else math.nan)
        for r in rows
        if not r["diverged_at_horizon_step"]
    ]


def seconds_per_epoch(run):
    with open(os.path.join(run, "metrics.csv")) as f:
        t = [float(r["elapsed_s"]) for r in csv.DictReader(f)]
    return (t[-1] - t[0]) / (len(t) - 1) if len(t) > 1 else math.nan


def at_epoch(curve, e):
    for (e0, r0, n0), (e1, r1, n1) in zip(curve, curve[1:]):
        if e0 <= e <= e1 and e1 > e0:
            w = (e - e0) / (e1 - e0)
            return math.exp((1 - w) * math.log(r0) + w * math.log(r1)), (1 - w) * n0 + w * n1
    return None


def cell(values, digits):
    if not values:
        return "–"
    m = statistics.mean(values)
    if len(values) == 1:
        return f"{m:.{digits}f}"
    return f"{m:.{digits}f} ± {statistics.stdev(values):.{digits}f}"


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("models", nargs="+", help="LABEL=RUN,RUN,…")
    p.add_argument("--epochs", default="50,100,200,400")
    p.add_argument("--zero-based", action="store_true")
    a = p.parse_args()
    epochs = [int(e) for e in a.epochs.split(",")]
    groups = []
    for m in a.models:
        label, _, runs = m.partition("=")
        if not runs:
            p.error(f"{m!r}: give a model as LABEL=RUN,RUN,…")
        runs = [r for r in runs.split(",") if r]
        groups.append((label, runs, [read_curve(r, a.zero_based) for r in runs]))
    print("| model | seeds | s per epoch |")
    print("|---|---:|---:|")
    for label, runs, _ in groups:
        print(f"| {label} | {len(runs)} | {cell([seconds_per_epoch(r) for r in runs], 2)} |")
    print()
    print("| epoch | " + " | ".join(f"{g[0]} RMSE | {g[0]} NLL" for g in groups) + " |")
    print("|---:|" + "---:|---:|" * len(groups))
    for e in epochs:
        cells = []
        for _, _, curves in groups:
            v = [x for x in (at_epoch(c, e) for c in curves) if x]
            cells += [cell([x[0] for x in v], 4), cell([x[1] for x in v], 2)]
        print(f"| {e} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
