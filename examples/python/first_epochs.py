"""The first epochs of training, from the run folders' metrics.csv: the training loss, the
gradient's global norm before the clip (mean and largest over each epoch's steps) and the share
of steps the clip cut, mean ± std over the seeds of each model, at chosen epochs.

    python examples/python/first_epochs.py "MTS3 (default)=runs/a-seed0,runs/a-seed1" \\
        "GRU=runs/g-seed0,runs/g-seed1" --epochs 1,2,5,10,20,50,90 [--clip 5]

Prints one markdown table (docs/RESULTS.md, "The first epochs: loss and gradient norm").
Needs only the standard library.
"""

import argparse
import csv
import math
import os
import sys


def read(run):
    with open(os.path.join(run, "metrics.csv")) as f:
        rows = list(csv.DictReader(f))
    if rows and "grad_norm_mean" not in rows[0]:
        raise SystemExit(f"error: {run}/metrics.csv has no gradient norms (written before them)")
    return {int(r["epoch"]): r for r in rows}


def cell(values, digits):
    if not values:
        return "–"
    m = sum(values) / len(values)
    if len(values) == 1:
        return f"{m:.{digits}f}"
    s = math.sqrt(sum((v - m) ** 2 for v in values) / (len(values) - 1))
    return f"{m:.{digits}f} ± {s:.{digits}f}"


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("models", nargs="+", help="LABEL=RUN,RUN,…")
    p.add_argument("--epochs", default="1,2,5,10,20,50,90")
    a = p.parse_args()
    epochs = [int(e) for e in a.epochs.split(",")]
    print("| model | epoch | seeds | training loss | grad norm (mean) | grad norm (max) | clipped |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for m in a.models:
        label, _, runs = m.partition("=")
        logs = [read(r) for r in runs.split(",") if r]
        for e in epochs:
            at = [l[e] for l in logs if e in l]
            col = lambda k: [float(r[k]) for r in at]  # noqa: E731
            print(
                f"| {label} | {e} | {len(at)} | {cell(col('train_nll'), 3)} "
                f"| {cell(col('grad_norm_mean'), 2)} | {cell(col('grad_norm_max'), 2)} "
                f"| {cell(col('clipped'), 2)} |"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
