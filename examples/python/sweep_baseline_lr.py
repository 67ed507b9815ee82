"""The learning-rate sweep behind the swept rates of the preset table (docs/cluster.md, "The
learning rates appendix E does not give"): for each baseline kind and dataset where the paper's
appendix E gives no learning rate, a Ray Tune sweep with ASHA over a grid of rates, each trial
the reproduce plan's paper-size configuration of that kind and dataset (seed 0), capped at
``--max-epochs``; the rate of the trial with the best validation NLL is chosen.

    MTS3_SCHUNK_DIR=../shared/data/schunk-arm python examples/python/sweep_baseline_lr.py \\
        --storage /tmp/mts3-lr-sweep [--address auto] [--only schunk] [--kinds gru,lstm]

Prints one markdown table per sweep and, last, the chosen rates. Needs the package with its
``ray`` extra (``pip install './crates/python[ray]'``).
"""

import argparse
import json
import pathlib
import sys

import mts3.ray as mray
import mts3.ray.tune as mt

# (kind, dataset) pairs appendix E gives no rate for, among the built-in datasets whose epochs
# cost seconds (the Transformers' cost 17-120 s an epoch: docs/reproduce.md).
PAIRS = [
    ("lstm", "schunk"),
    ("gru", "schunk"),
    ("rkn", "schunk"),
    ("hip-rssm", "schunk"),
    ("lstm", "switching-lds"),
    ("gru", "switching-lds"),
    ("rkn", "switching-lds"),
    ("hip-rssm", "switching-lds"),
    ("rkn", "payload-arm"),
    ("hip-rssm", "payload-arm"),
]
RATES = [3e-4, 1e-3, 3e-3, 1e-2]


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--storage", required=True)
    p.add_argument("--address", default=None)
    p.add_argument("--only", action="append", default=[], help="datasets")
    p.add_argument("--kinds", default="", help="comma-separated kinds")
    p.add_argument("--max-epochs", type=int, default=30)
    p.add_argument("--grace-period", type=int, default=5)
    a = p.parse_args()
    from ray import tune

    storage = pathlib.Path(a.storage).resolve()
    kinds = [k for k in a.kinds.split(",") if k]
    chosen = {}
    for kind, dataset in PAIRS:
        if (a.only and dataset not in a.only) or (kinds and kind not in kinds):
            continue
        plan = storage / "plans" / f"{kind}-{dataset}"
        mray.write_plan(plan, budget="default", seeds=1, only=[dataset, kind, "models"])
        (run,) = mray.read_plan(plan)
        grid = mt.sweep(
            str(plan / run.dir / "config.toml"),
            {"train.lr": tune.grid_search(RATES)},
            max_epochs=a.max_epochs,
            grace_period=a.grace_period,
            storage_path=str(storage / "tune"),
            name=f"{kind}-{dataset}",
            address=a.address,
            # One trial at a time: each takes the run's 2 threads.
            max_concurrent_trials=1,
        )
        print(f"\n### {kind} on {dataset}\n\n{mt.summary(grid)}", flush=True)
        best = min(
            (
                r
                for r in grid
                if r.metrics_dataframe is not None
                and not r.error
                and not (r.metrics or {}).get("diverged")
            ),
            key=lambda r: r.metrics_dataframe["val_nll"].min(),
        )
        chosen[f"{kind} {dataset}"] = best.config["train.lr"]
    print("\nchosen:", json.dumps(chosen, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
