"""The analysis scripts of examples/python against the runs they read: `patience_stops.py`
says where a patience would have ended a longer run, and a run trained with that patience by
`mts3 train` ends there, with the same epochs (training does not depend on the patience)."""

import csv
import importlib.util
import math
import subprocess
import sys

from conftest import ROOT, TINY_TOML

SCRIPT = ROOT / "examples" / "python" / "patience_stops.py"


def _script():
    spec = importlib.util.spec_from_file_location("patience_stops", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _train(cli, tmp_path, name, patience, fraction=0.0, extra=""):
    # A curriculum whose last stage starts at epoch 6 (0.05, 0.15, 0.25, 0.35 every 2 epochs).
    grown = f"patience_fraction = {fraction}\n" if fraction else ""
    train = (
        "[train]\nepochs = 40\nbatch_size = 8\n"
        f"patience = {patience}\n{grown}{extra}curriculum_start = 0.05\ncurriculum_increment = 0.1\n"
        "curriculum_every = 2\ncurriculum_max = 0.35\n"
    )
    text = TINY_TOML.replace("[train]\nepochs = 2\nbatch_size = 8\n", train)
    assert train in text
    cfg = tmp_path / f"{name}.toml"
    cfg.write_text(text)
    out = tmp_path / name
    subprocess.run(
        [cli, "train", "--config", str(cfg), "--out", str(out), "--quiet"],
        check=True,
        capture_output=True,
        text=True,
    )
    with open(out / "metrics.csv") as f:
        val = [float(r["val_nll"]) for r in csv.DictReader(f)]
    return out, val


def test_last_stage_epoch_is_the_trainers():
    s = _script()
    # The values crates/data/src/mask.rs's tests pin, and the property they check.
    assert s.last_stage_epoch(0.05, 0.1, 10, 0.75) == 70
    assert s.last_stage_epoch(0.2, 0.2, 1, 0.2) == 0
    assert s.last_stage_epoch(0.0, 0.0, 10, 0.5) == 0
    for start, inc, every, cap in [(0.0, 0.3, 4, 0.75), (0.1, 0.05, 3, 0.7), (0.05, 0.1, 2, 0.35)]:
        e = s.last_stage_epoch(start, inc, every, cap)
        assert e > 0 and min(start + inc * (e // every), cap) == cap
        assert min(start + inc * ((e - 1) // every), cap) < cap


def test_a_patience_run_stops_where_the_script_says(cli, tmp_path):
    s = _script()
    long_run, long_val = _train(cli, tmp_path, "long", 0)
    assert len(long_val) == 40
    stage, val, _, _ = s.read_run(long_run)
    assert stage == 6 and val == long_val
    patience = 3
    predicted = s.stop(val, stage, patience, None)
    _, short_val = _train(cli, tmp_path, "short", patience)
    if predicted is None:
        assert len(short_val) == 40
        return
    done, selected = predicted
    assert done >= stage + patience and done - selected >= patience
    assert len(short_val) == done, (predicted, short_val)
    assert short_val == long_val[:done]
    # The epoch limit stops a run that patience would not.
    assert s.stop(val, stage, 10**6, 12) == (12, 1 + min(range(12), key=val.__getitem__))


def test_a_growing_patience_run_stops_where_the_script_says(cli, tmp_path):
    s = _script()
    long_run, long_val = _train(cli, tmp_path, "long", 0)
    stage, val, _, _ = s.read_run(long_run)
    patience, fraction = 2, 0.9
    fixed = s.stop(val, stage, patience, None)
    grown = s.stop(val, stage, patience, None, fraction)
    assert fixed is not None, "the fixed patience never stops: the test proves nothing"
    _, short_val = _train(cli, tmp_path, "grown", patience, fraction)
    if grown is None:
        assert len(short_val) == 40
        return
    done, selected = grown
    assert done > fixed[0], (fixed, grown)
    assert done - selected >= max(patience, math.ceil(fraction * done))
    assert len(short_val) == done, (grown, short_val)
    assert short_val == long_val[:done]


def test_a_fraction_that_would_never_stop_is_refused(cli, tmp_path):
    run, _ = _train(cli, tmp_path, "refused", 0)
    out = subprocess.run(
        [sys.executable, str(SCRIPT), str(run), "--fraction", "1"],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 2 and out.stdout == ""
    assert "--fraction 1.0: must be in [0, 1)" in out.stderr.strip().splitlines()[-1]


def test_a_run_with_a_learning_rate_decay_is_refused(cli, tmp_path):
    decay = "lr = 0.01\nlr_decay = 0.5\nlr_decay_patience = 2\nlr_min = 0.001\n"
    run, _ = _train(cli, tmp_path, "decayed", 3, extra=decay)
    with open(run / "metrics.csv") as f:
        lrs = [float(r["lr"]) for r in csv.DictReader(f)]
    assert lrs[0] == 0.01 and all(0.001 <= b <= a for a, b in zip(lrs, lrs[1:])), lrs
    out = subprocess.run(
        [sys.executable, str(SCRIPT), str(run)], capture_output=True, text=True
    )
    assert out.returncode == 1 and out.stdout == "", out
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "lr_decay" in lines[0], out.stderr


def test_the_table_names_every_run(cli, tmp_path):
    run, val = _train(cli, tmp_path, "table", 0)
    out = subprocess.run(
        [sys.executable, str(SCRIPT), str(run), "--patience", "3,1000", "--max-epochs", "40"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    row = [line for line in out.splitlines() if line.startswith(f"| {run} |")]
    assert len(row) == 1, out
    assert f"| {len(val)} |" in row[0]
    # Patience 1000 never stops it; the limit of 40 epochs does.
    assert row[0].rstrip(" |").split(" | ")[-1].startswith("40 (")


SPECTRA = ROOT / "examples" / "python" / "transition_spectra.py"


def _spectra(*args):
    return subprocess.run(
        [sys.executable, str(SPECTRA), *map(str, args)], capture_output=True, text=True
    )


def _rho(out, run, name):
    rows = [line for line in out.splitlines() if line.startswith(f"| {run} | {name} |")]
    assert len(rows) == 1, out
    return float(rows[0].split(" | ")[2])


def test_transition_spectra_reads_the_bound_a_config_asks_for(cli, tmp_path):
    """A stable run's transitions (either projection) are inside 0.9999; the paper's initial
    `A` has radius √1.04 per step, and two epochs do not bring it inside 1."""
    runs = {}
    for name, keys in [
        ("rescale", ""),
        ("clip", 'stable_projection = "clip_eigenvalues"\n'),
        ("paper", "stable_transitions = false\n"),
    ]:
        text = TINY_TOML.replace("[model]\n", f"[model]\n{keys}")
        cfg = tmp_path / f"{name}.toml"
        cfg.write_text(text)
        runs[name] = tmp_path / name
        subprocess.run(
            [cli, "train", "--config", str(cfg), "--out", str(runs[name]), "--quiet"],
            check=True,
            capture_output=True,
            text=True,
        )
    done = _spectra(*runs.values(), "--above", "0.5")
    assert done.returncode == 0, done.stderr
    for name in ["rescale", "clip"]:
        for t in ["fast.A", "level1.X"]:
            assert _rho(done.stdout, runs[name], t) <= 0.9999 + 1e-6
    assert _rho(done.stdout, runs["paper"], "fast.A") > 1.0
    # Not a run folder: one line on stderr, exit 1.
    bad = _spectra(tmp_path / "missing")
    assert bad.returncode == 1 and bad.stderr.count("\n") == 1, bad.stderr
