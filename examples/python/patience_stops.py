"""Where a patience rule would have ended a run, from the metrics.csv of a longer run.

The convergence budget ends a run once its validation NLL has not improved for `patience`
epochs, counted from the curriculum's last stage (`[train] patience`; `Curriculum::
last_stage_epoch` in crates/data/src/mask.rs). Training does not depend on the patience, so a
run trained longer (with `--minutes`, or `patience = 0`) shows where each patience would have
stopped it, which epoch it would have selected, and how much better the validation NLL became
afterwards: whether the rule found convergence or a plateau of a noisy validation split.
`--fraction F` grows each patience with the epochs trained, as `[train] patience_fraction`
does (`TrainConfig::patience_at`): a stop needs `max(patience, ceil(F * epochs trained))` epochs
without a better validation NLL.
Where the run's curve.csv (`mts3 train --curve`) scored the selected model, its test RMSE and
NLL are printed too: the scores the run with that patience would have reported. `--max-epochs`
adds the convergence budget's cap (the preset's epochs). Standard library only (Python 3.11:
tomllib).

    python examples/python/patience_stops.py runs/mts3-seed0 runs/gru-seed0 --patience 20,50,100 \
        --max-epochs 500
    python examples/python/patience_stops.py runs/mts3-seed0 --patience 20 --fraction 0.5

`--zero-based` reads metrics.csv files written before epochs were numbered from 1 there (the
stop epochs are printed numbered from 1 either way). A run trained with a learning-rate decay
(`[train] lr_decay`) is refused: its epochs after a plateau depend on the rule.
"""
import argparse
import csv
import math
import os
import tomllib


def last_stage_epoch(start, increment, every, cap):
    """`Curriculum::last_stage_epoch`: the first 0-based epoch whose masking rate is the cap."""

    def p_task(epoch):
        return min(start + increment * (epoch // every), cap)

    if p_task(0) >= cap or increment <= 0.0:
        return 0
    stages = int(-(-(cap - start) // increment)) + 1
    for k in range(1, stages + 1):
        if p_task(k * every) >= cap:
            return k * every
    return stages * every


def read_run(run):
    with open(os.path.join(run, "config.toml"), "rb") as f:
        train = tomllib.load(f)["train"]
    stage = last_stage_epoch(
        train["curriculum_start"],
        train["curriculum_increment"],
        train["curriculum_every"],
        train["curriculum_max"],
    )
    with open(os.path.join(run, "metrics.csv")) as f:
        rows = list(csv.DictReader(f))
    # Under `[train] lr_decay` the epochs after a plateau depend on the rule that ended it, so
    # a replay of another patience would describe epochs this run never trained.
    if train.get("lr_decay", 0.0) > 0.0 or len({r.get("lr") for r in rows} - {None}) > 1:
        raise SystemExit(
            f"error: {run} was trained with a learning-rate decay ([train] lr_decay): its "
            "epochs depend on its plateaus, so no other patience can be replayed on them"
        )
    val = [float(r["val_nll"]) for r in rows]
    seconds = [float(r["elapsed_s"]) for r in rows]
    curve = {}
    path = os.path.join(run, "curve.csv")
    if os.path.exists(path):
        with open(path) as f:
            for r in csv.DictReader(f):
                nll = float(r["test_nll"]) if r["test_nll"] else float("nan")
                curve[int(r["selected_epoch"])] = (float(r["test_rmse"]), nll)
    return stage, val, seconds, curve


def patience_at(patience, fraction, done):
    """`TrainConfig::patience_at`: the patience after `done` epochs, grown by `fraction` (the
    tolerance keeps 0.1 * 30 at 3, as the Rust code does)."""
    return max(patience, math.ceil(fraction * done - 1e-9))


def stop(val, stage, patience, max_epochs, fraction=0.0):
    """(epochs done at the stop, the selected epoch), both from 1; None if the run never stops."""
    best, best_done = None, 0
    for i, v in enumerate(val):
        done = i + 1
        if best is None or v < best:
            best, best_done = v, done
        if done - best_done >= patience_at(patience, fraction, done) and done - stage >= patience:
            return done, best_done
        if max_epochs is not None and done >= max_epochs:
            return done, best_done
    return None


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", help="run folders with config.toml and metrics.csv")
    p.add_argument("--patience", default="20,50,100,200")
    p.add_argument("--max-epochs", type=int, help="the epoch limit (none by default)")
    p.add_argument("--fraction", type=float, default=0.0,
                   help="grow each patience to this share of the epochs trained (0: fixed)")
    p.add_argument("--zero-based", action="store_true")
    a = p.parse_args()
    patiences = [int(x) for x in a.patience.split(",")]
    if not 0.0 <= a.fraction < 1.0:
        p.error(f"--fraction {a.fraction}: must be in [0, 1) (1 would never stop)")
    # Every run read (and refused) before the table starts.
    runs = [(run, read_run(run)) for run in a.runs]
    grown = f" grown to {a.fraction} x epochs" if a.fraction > 0 else ""
    print("| run | epochs trained | best val NLL (epoch) | "
          + " | ".join(f"patience {q}{grown}: stop (min), selected, val NLL; test RMSE, NLL"
                       for q in patiences)
          + " |")
    print("|---|---:|---:|" + "---:|" * len(patiences))
    for run, (stage, val, seconds, curve) in runs:
        if a.zero_based:
            curve = {e + 1: v for e, v in curve.items()}
        best = min(range(len(val)), key=val.__getitem__)
        cells = []
        for q in patiences:
            s = stop(val, stage, q, a.max_epochs, a.fraction)
            if s is None:
                cells.append(f"not within {len(val)}")
                continue
            done, sel = s
            cell = f"{done} ({seconds[done - 1] / 60:.1f}), {sel}, {val[sel - 1]:.2f}"
            if sel in curve:
                rmse, nll = curve[sel]
                cell += f"; {rmse:.4g}, {nll:.2f}"
            cells.append(cell)
        print(f"| {run} | {len(val)} | {val[best]:.2f} ({best + 1}) | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
