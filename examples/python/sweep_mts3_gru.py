"""What limits MTS3 against the GRU: one Ray Tune sweep per kind and dataset over the learning
rate, the window H and the batch size, with ASHA on the validation NLL (docs/RESULTS.md, "The
sweep: learning rate, H and batch size for MTS3 and the GRU").

Each trial is the reproduce plan's configuration of the kind and dataset (the default MTS3, with
stable transitions; the GRU at appendix E's sizes), seed 0, one thread, with these keys set:

- ``train.lr``: the plan's rate ÷ 3, × 1 and × 3 (MTS3: 1e-3, 3e-3, 1e-2);
- the window H (MTS3's slow stride ``model.strides``, the GRU's ``model.window``, which sets its
  mask width): the plan's H ÷ 3, × 1 and × 2;
- ``train.batch_size``: the plan's ÷ 4 and × 1.

The observed context is held at the plan's 2 windows in steps (``train.context_steps``), so
every trial of a dataset is scored on the same protocol whatever its H; the context itself is
not swept, since it is the protocol, and a validation NLL under another context is another
task's. ASHA stops trials at 10 and 30 epochs; the rest train ``--max-epochs``.

    MTS3_SCHUNK_DIR=../shared/data/schunk-arm python examples/python/sweep_mts3_gru.py \\
        --storage /tmp/mts3-sweep [--address auto] [--only schunk] [--kinds mts3,gru]

Prints one markdown table per sweep (best validation NLL of each trial, its 90 % coverage, the
epochs it trained, its seconds per epoch) and, last, the best trial of each sweep. Needs the
package with its ``ray`` extra (``pip install './crates/python[ray]'``).
"""

import argparse
import pathlib
import sys

import mts3
import mts3.ray as mray
import mts3.ray.tune as mt

DATASETS = ["schunk", "switching-lds", "payload-arm"]
SWEPT = ("train.lr", "train.batch_size", "model.strides", "model.window")
KINDS = ["mts3", "gru"]


def space(kind: str, cfg: dict):
    """The grid around the plan's configuration ``cfg`` (a config as a dict)."""
    from ray import tune

    train, model = cfg["train"], cfg["model"]
    h = model["strides"][0] if kind == "mts3" else model["window"]
    seq_len = cfg["data"]["seq_len"]
    windows = [w for w in (h // 3, h, 2 * h) if w > 0 and seq_len % w == 0]
    lrs = [1e-3, 3e-3, 1e-2] if kind == "mts3" else [train["lr"] / 3, train["lr"], train["lr"] * 3]
    b = train["batch_size"]
    grid = {
        "train.lr": tune.grid_search([float(f"{x:.3g}") for x in lrs]),
        "train.batch_size": tune.grid_search(sorted({max(1, b // 4), b})),
        # The same protocol for every H: the plan's 2 windows, in steps; bins of 2 windows.
        "train.context_steps": 2 * h,
        "eval.bin_width": 2 * h,
        "train.patience": 0,
    }
    if kind == "mts3":
        grid["model.strides"] = tune.grid_search([[w] for w in windows])
    else:
        grid["model.window"] = tune.grid_search(windows)
    return grid


def seconds_per_epoch(r) -> float:
    df = r.metrics_dataframe
    return float(df["epoch_s"].median()) if df is not None and "epoch_s" in df else float("nan")


def trials_table(grid) -> str:
    """One row per trial, best validation NLL first: its swept keys, the best validation NLL
    over its epochs and that epoch's 90 % coverage, its epochs (fewer than the most: ASHA
    stopped it), its median seconds per epoch."""
    rows = []
    for r in grid:
        df = r.metrics_dataframe
        keys = [str(r.config.get(k, "")) for k in SWEPT if k in r.config]
        if df is None or "val_nll" not in df or (r.metrics or {}).get("diverged"):
            rows.append((float("inf"), keys, "–", "–", "–", "diverged" if r.metrics else "error"))
            continue
        i = df["val_nll"].idxmin()
        rows.append(
            (
                float(df["val_nll"][i]),
                keys,
                f"{float(df['val_coverage_90'][i]):.3f}",
                str(int(df["epochs"].max())),
                f"{seconds_per_epoch(r):.2f}",
                "",
            )
        )
    names = [k for k in SWEPT if any(k in r.config for r in grid)]
    lines = [
        "| " + " | ".join(names + ["best val NLL", "cov 90 %", "epochs", "s per epoch", ""]) + " |",
        "|" + "---|" * len(names) + "---:|---:|---:|---:|---|",
    ]
    for nll, keys, cov, epochs, sec, note in sorted(rows, key=lambda r: r[0]):
        lines.append("| " + " | ".join(keys + [f"{nll:.4f}", cov, epochs, sec, note]) + " |")
    return "\n".join(lines) + "\n"


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--storage", required=True)
    p.add_argument("--address", default=None)
    p.add_argument("--only", action="append", default=[], help="datasets")
    p.add_argument("--kinds", default="", help="comma-separated kinds (mts3, gru)")
    p.add_argument("--max-epochs", type=int, default=90)
    p.add_argument("--grace-period", type=int, default=10)
    p.add_argument("--concurrent", type=int, default=2, help="trials at a time (one thread each)")
    a = p.parse_args()

    storage = pathlib.Path(a.storage).resolve()
    kinds = [k for k in a.kinds.split(",") if k] or KINDS
    best = []
    for dataset in DATASETS:
        if a.only and dataset not in a.only:
            continue
        for kind in kinds:
            plan = storage / "plans" / f"{kind}-{dataset}"
            mray.write_plan(plan, budget="default", seeds=1, only=[dataset, kind, "models"])
            runs = mray.read_plan(plan)
            # MTS3's plan holds the paper's and the stable model: the sweep is of the default.
            (run,) = [
                r
                for r in runs
                if kind != "mts3"
                or mts3.Config.from_toml((plan / r.dir / "config.toml").read_text()).to_dict()[
                    "model"
                ].get("stable_transitions")
            ]
            path = plan / run.dir / "config.toml"
            cfg = mts3.Config.from_toml(path.read_text()).to_dict()
            # One thread a trial, in the base itself: a trial asks Ray for the base's threads.
            one_thread = plan / "base-1-thread.toml"
            one_thread.write_text(mt.config_with(path.read_text(), {"train.threads": 1}))
            grid = mt.sweep(
                str(one_thread),
                space(kind, cfg),
                max_epochs=a.max_epochs,
                grace_period=a.grace_period,
                reduction_factor=3,
                storage_path=str(storage / "tune"),
                name=f"{kind}-{dataset}",
                address=a.address,
                max_concurrent_trials=a.concurrent,
            )
            print(f"\n### {kind} on {dataset}\n\n{trials_table(grid)}", flush=True)
            ok = [
                r
                for r in grid
                if r.metrics_dataframe is not None
                and "val_nll" in r.metrics_dataframe
                and not r.error
                and not (r.metrics or {}).get("diverged")
            ]
            if ok:
                r = min(ok, key=lambda r: r.metrics_dataframe["val_nll"].min())
                keys = {k: v for k, v in r.config.items() if k in SWEPT}
                best.append(
                    f"| {kind} | {dataset} | {keys} | {r.metrics_dataframe['val_nll'].min():.4f} "
                    f"| {int(r.metrics_dataframe['epochs'].max())} | {seconds_per_epoch(r):.2f} |"
                )
    print("\n| kind | dataset | best trial | val NLL | epochs | s per epoch |")
    print("|---|---|---|---:|---:|---:|")
    print("\n".join(best))
    return 0


if __name__ == "__main__":
    sys.exit(main())
