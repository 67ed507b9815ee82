"""Hyperparameter sweeps with Ray Tune: a trial is one run config trained in its own run folder.

:func:`trainable` is a Tune function trainable. It trains a base config with the trial's keys
set (any config keys: ``"train.lr"``, ``"model.latent"``, or a key that names its section by
itself, ``"lr"``), reports after every epoch (``val_nll``, ``val_coverage_90``, ``train_nll``,
``epoch_s``, ``epochs``, the gradient norm's ``grad_norm_mean`` and ``grad_norm_max`` before the
clip, the share of steps ``clipped`` and the epoch's learning rate ``lr``) and checkpoints through the run folder (its training state and best
checkpoint), so that a scheduler such as ASHA stops bad trials early and a restored trial
continues with the numbers it would have had::

    from ray import tune
    import mts3.ray.tune as mt

    grid = mt.sweep(
        "runs/gru-schunk/config.toml",
        {"train.lr": tune.grid_search([1e-4, 3e-4, 1e-3, 3e-3])},
        max_epochs=200,
        storage_path="/shared/tune",
    )
    print(mt.summary(grid))

From the command line: ``python -m mts3.ray sweep --address auto --config base.toml
--search train.lr=1e-4,3e-4,1e-3,3e-3 --max-epochs 200 --storage /shared/tune``.
"""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import tempfile
import time
from typing import Any, Dict, Mapping, Optional

from .. import Config, _mts3

__all__ = ["config_with", "summary", "sweep", "trainable"]

# The files of a run folder a trial's checkpoint holds: enough to continue it (the state) and
# to use it (the selected model, its config, the epochs so far).
_CHECKPOINT_FILES = (
    "config.toml",
    "train-state.safetensors",
    "checkpoint.safetensors",
    "metrics.csv",
    "data.json",
    "split.json",
)


def config_with(base: str, keys: Mapping[str, Any]) -> str:
    """The TOML text of ``base`` (TOML text) with ``keys`` set: ``"section.key"`` or a key that
    names its section by itself. Unknown keys are refused by name (``ValueError``)."""
    sections: Dict[str, Dict[str, Any]] = {}
    plain: Dict[str, Any] = {}
    for k, v in keys.items():
        if "." in k:
            section, key = k.split(".", 1)
            sections.setdefault(section, {})[key] = v
        else:
            plain[k] = v
    return Config.from_toml(base).replace(**plain, **sections).to_toml()


def _base_text(base: Any) -> "tuple[str, str]":
    """The base config's text and the file its relative paths are relative to."""
    if isinstance(base, Config):
        return base.to_toml(), str(pathlib.Path.cwd() / "config.toml")
    text = str(base)
    if "\n" not in text and pathlib.Path(text).is_file():
        path = pathlib.Path(text).resolve()
        return path.read_text(encoding="utf-8"), str(path)
    return text, str(pathlib.Path.cwd() / "config.toml")


def trainable(config: Dict[str, Any], *, base: str, config_file: str, checkpoint_every: int = 5):
    """The body of one Tune trial: ``base`` (TOML text, read from ``config_file``) with the keys
    of ``config`` set, trained in a run folder of the trial; a report per epoch, with a
    checkpoint every ``checkpoint_every`` epochs (and at the last)."""
    from ray import tune

    text = config_with(base, config)
    run_dir = pathlib.Path(tempfile.mkdtemp(prefix="mts3-trial-")) / "run"
    restored = tune.get_checkpoint()
    if restored is not None:
        with restored.as_directory() as d:
            shutil.copytree(d, run_dir)
    last = {"t": time.monotonic()}

    def on_epoch(e: Dict[str, Any]) -> None:
        now = time.monotonic()
        metrics = {
            "val_nll": e["val_nll"],
            "val_coverage_90": e["val_coverage_90"],
            "train_nll": e["train_nll"],
            "epoch_s": now - last["t"],
            "epochs": e["epochs_done"],
            "is_best": e["is_best"],
            "grad_norm_mean": e["grad_norm_mean"],
            "grad_norm_max": e["grad_norm_max"],
            "clipped": e["clipped"],
            "lr": e["lr"],
        }
        last["t"] = now
        if e["epochs_done"] % checkpoint_every == 0 or e["is_last"]:
            with tempfile.TemporaryDirectory() as snap:
                for name in _CHECKPOINT_FILES:
                    if (run_dir / name).is_file():
                        shutil.copy2(run_dir / name, pathlib.Path(snap) / name)
                tune.report(metrics, checkpoint=tune.Checkpoint.from_directory(snap))
        else:
            tune.report(metrics)

    try:
        result = json.loads(_mts3.train_config(text, config_file, str(run_dir), callback=on_epoch))
    finally:
        shutil.rmtree(run_dir.parent, ignore_errors=True)
    if result.get("diverged"):
        # A result for the scheduler to rank (infinitely bad), not an error of the trial.
        tune.report(
            {
                "val_nll": float("inf"),
                "val_coverage_90": 0.0,
                "train_nll": float("inf"),
                "epoch_s": 0.0,
                "epochs": 0,
                "is_best": False,
                "diverged": result["diverged"],
            }
        )


def sweep(
    base: Any,
    space: Mapping[str, Any],
    *,
    max_epochs: int,
    num_samples: int = 1,
    metric: str = "val_nll",
    mode: str = "min",
    grace_period: int = 1,
    reduction_factor: int = 2,
    scheduler: Any = "asha",
    storage_path: Optional[str] = None,
    name: Optional[str] = None,
    address: Optional[str] = None,
    checkpoint_every: int = 5,
    max_concurrent_trials: Optional[int] = None,
    verbose: int = 0,
):
    """Sweeps ``space`` (config keys to Tune search spaces or values) around ``base`` (a config
    file, TOML text or :class:`mts3.Config`), each trial on its ``[train] threads`` CPUs and at
    most ``max_epochs`` epochs, with ASHA on ``metric`` (``scheduler="asha"``; or any Tune
    scheduler, or ``None``); a checkpoint of the run folder every ``checkpoint_every`` epochs and
    at the last. Returns Tune's ``ResultGrid``."""
    import ray
    from ray import tune
    from ray.tune.schedulers import ASHAScheduler

    if not ray.is_initialized():
        ray.init(address=address, log_to_driver=False, configure_logging=False)
    text, config_file = _base_text(base)
    # The cap on every trial; ASHA stops the bad ones at its rungs before it.
    text = config_with(text, {"train.epochs": max_epochs, "train.time_budget_s": 0.0})
    threads = Config.from_toml(text).to_dict()["train"]["threads"]
    if scheduler == "asha":
        scheduler = ASHAScheduler(
            time_attr="training_iteration",
            max_t=max_epochs,
            grace_period=grace_period,
            reduction_factor=reduction_factor,
        )
    fn = tune.with_parameters(
        trainable, base=text, config_file=config_file, checkpoint_every=checkpoint_every
    )
    tuner = tune.Tuner(
        tune.with_resources(fn, {"cpu": threads}),
        param_space=dict(space),
        tune_config=tune.TuneConfig(
            metric=metric,
            mode=mode,
            scheduler=scheduler,
            num_samples=num_samples,
            max_concurrent_trials=max_concurrent_trials,
        ),
        run_config=tune.RunConfig(
            name=name,
            storage_path=None if storage_path is None else os.path.abspath(storage_path),
            verbose=verbose,
            # A few recent run-folder checkpoints per trial: a restored trial goes back at most
            # `checkpoint_every` epochs; keeping every one would make Tune snapshot each time.
            checkpoint_config=tune.CheckpointConfig(num_to_keep=3),
        ),
    )
    return tuner.fit()


def summary(grid, metric: str = "val_nll") -> str:
    """A markdown table of a sweep's trials: their keys, the best ``metric`` over the epochs,
    the epochs trained and whether the scheduler stopped the trial early."""
    rows = []
    for r in grid:
        df = r.metrics_dataframe
        best = float(df[metric].min()) if df is not None and metric in df else float("nan")
        cov = (
            float(df.loc[df[metric].idxmin(), "val_coverage_90"])
            if df is not None and metric in df
            else float("nan")
        )
        epochs = int(df["epochs"].max()) if df is not None and "epochs" in df else 0
        diverged = bool(r.metrics and r.metrics.get("diverged"))
        rows.append((r.config, best, cov, epochs, "diverged" if diverged else r.error))
    keys = sorted({k for c, *_ in rows for k in c})
    head = "| " + " | ".join(keys + [f"best {metric}", "its 90 % coverage", "epochs", ""]) + " |"
    lines = [head, "|" + "---|" * (len(keys) + 4)]
    most = max((e for *_, e, _ in rows), default=0)
    for c, best, cov, epochs, err in sorted(rows, key=lambda r: r[1]):
        note = err if err == "diverged" else ("error" if err else ("stopped early" if epochs < most else ""))
        cells = [str(c.get(k, "")) for k in keys] + [f"{best:.4f}", f"{cov:.3f}", str(epochs), note]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
