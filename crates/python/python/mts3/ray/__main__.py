"""``python -m mts3.ray reproduce --address ADDRESS --storage DIR [--only …] [--quick]
[--budget …]``: the experiments of ``cargo xtask reproduce`` on a Ray cluster.

``python -m mts3.ray sweep --address ADDRESS --config BASE.toml --search KEY=SPACE …
--max-epochs N --storage DIR``: a Ray Tune sweep with ASHA over config keys (``mts3.ray.tune``).
"""

from __future__ import annotations

import argparse
import math
import sys

from . import reproduce

# What the program reports as one line and exit 1, as the `mts3` program does.
USER_ERRORS = (ValueError, OSError, RuntimeError, ImportError)


def _fail(e: BaseException) -> int:
    print(f"error: {' '.join(str(e).split())}", file=sys.stderr)
    return 1


def parse_space(text: str):
    """``KEY=SPACE``: ``a,b,c`` (a grid of values), ``loguniform:LO:HI``, ``uniform:LO:HI`` or
    ``choice:a,b,c``; values are numbers where they parse as numbers."""
    from ray import tune

    if "=" not in text:
        raise ValueError(f"--search {text}: give KEY=SPACE, e.g. train.lr=1e-4,1e-3")
    key, space = text.split("=", 1)

    def value(v: str):
        for cast in (int, float):
            try:
                x = cast(v)
            except ValueError:
                continue
            if isinstance(x, float) and not math.isfinite(x):
                raise ValueError(f"--search {text}: {v} is not a finite number")
            return x
        return {"true": True, "false": False}.get(v, v)

    kind, _, rest = space.partition(":")
    if kind in ("loguniform", "uniform") and rest:
        lo, _, hi = rest.partition(":")
        lo, hi = float(lo), float(hi)
        if not lo < hi or (kind == "loguniform" and lo <= 0):
            raise ValueError(f"--search {text}: need LO < HI (and LO > 0 for loguniform)")
        return key, getattr(tune, kind)(lo, hi)
    if kind == "choice" and rest:
        return key, tune.choice([value(v) for v in rest.split(",")])
    return key, tune.grid_search([value(v) for v in space.split(",")])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mts3.ray")
    sub = parser.add_subparsers(dest="command", required=True)
    r = sub.add_parser(
        "reproduce",
        help="run the reproduction plan on a Ray cluster and write its tables",
    )
    r.add_argument("--address", required=True, help="the Ray cluster (auto, or HOST:PORT)")
    r.add_argument(
        "--storage",
        required=True,
        help="folder every node sees: the run folders, the plan (STORAGE/plan) and the tables",
    )
    r.add_argument("--only", action="append", default=[], help="datasets, kinds or experiments")
    r.add_argument("--quick", action="store_true", help="the pipeline check: small models, 2 epochs")
    r.add_argument("--full", action="store_true", help="the paper's epochs (as --budget full)")
    r.add_argument("--budget", choices=["quick", "default", "full", "converge"])
    r.add_argument("--seeds", type=int, help="seeds per configuration (default 3, 2 with --quick)")
    r.add_argument("--docs", help="also write DOCS/RESULTS.md's generated part and DOCS/img/")
    r.add_argument("--commit", help="the commit the code came from, named in the tables")
    r.add_argument(
        "--no-shared-storage",
        action="store_true",
        help="the nodes do not see STORAGE: each task returns its finished run folder",
    )
    r.add_argument("--max-retries", type=int, default=3, help="retries of a run whose worker died")
    w = sub.add_parser("sweep", help="a Ray Tune sweep with ASHA over config keys")
    w.add_argument("--address", help="the Ray cluster (auto, or HOST:PORT; default: a local one)")
    w.add_argument("--config", required=True, help="the base run config (TOML)")
    w.add_argument(
        "--search",
        action="append",
        required=True,
        help="KEY=SPACE: a,b,c | loguniform:LO:HI | uniform:LO:HI | choice:a,b,c (repeatable)",
    )
    w.add_argument("--max-epochs", type=int, required=True, help="the epoch cap of every trial")
    w.add_argument("--samples", type=int, default=1, help="samples of the space (grids: repeats)")
    w.add_argument("--grace-period", type=int, default=1, help="ASHA's first rung, in epochs")
    w.add_argument("--storage", help="Tune's storage path (trials, checkpoints)")
    w.add_argument("--name", help="the experiment's name under the storage path")
    a = parser.parse_args(argv)
    if a.command == "sweep":
        return _sweep(a)
    if a.full:
        if a.quick or a.budget not in (None, "full"):
            print("error: --full names a budget: give one of --quick, --full, --budget", file=sys.stderr)
            return 1
        a.budget = "full"
    try:
        md = reproduce(
            a.address,
            a.storage,
            quick=a.quick,
            budget=a.budget,
            seeds=a.seeds,
            only=a.only,
            docs=a.docs,
            commit=a.commit,
            shared_storage=not a.no_shared_storage,
            max_retries=a.max_retries,
        )
    except USER_ERRORS as e:
        return _fail(e)
    except KeyboardInterrupt:
        print("error: interrupted; run the same command again to go on", file=sys.stderr)
        return 130
    print(md)
    return 0


def _sweep(a) -> int:
    try:
        from . import tune as mt

        space = dict(parse_space(s) for s in a.search)
        grid = mt.sweep(
            a.config,
            space,
            max_epochs=a.max_epochs,
            num_samples=a.samples,
            grace_period=a.grace_period,
            storage_path=a.storage,
            name=a.name,
            address=a.address,
        )
    except USER_ERRORS as e:
        return _fail(e)
    print(mt.summary(grid))
    return 0


if __name__ == "__main__":
    sys.exit(main())
