"""`mts3.ray` on a real Ray cluster of two nodes on this machine (``ray start --head`` on
127.0.0.1 and a second ``ray start --address``: two raylets): the quick plan equals the local
executor's numbers, a killed worker's run is resumed to the same bytes, a stopped driver skips
what is finished, and a Tune sweep with ASHA stops a trial early.

Each node is started as a process of its own session; the fixture stops exactly those
sessions' processes (by process id, never by name), also when a test fails. Skipped without
Ray unless ``MTS3_REQUIRE_RAY`` is set (CI sets it)."""

import json
import os
import pathlib
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time

import pytest

import mts3
from mts3 import _mts3

if os.environ.get("MTS3_REQUIRE_RAY"):
    import ray  # noqa: F401 - CI requires it: a missing Ray fails here
else:
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install './crates/python[ray]')")

import mts3.ray as mray  # noqa: E402

RAY = str(pathlib.Path(sys.executable).with_name("ray"))


def _session_of(pid: int):
    try:
        stat = pathlib.Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    # Fields after the command's closing parenthesis: state, ppid, pgrp, session.
    return int(stat.rsplit(")", 1)[1].split()[3])


def _pids_of_session(sid: int):
    pids = []
    for p in pathlib.Path("/proc").iterdir():
        if p.name.isdigit() and _session_of(int(p.name)) == sid:
            pids.append(int(p.name))
    return pids


class Node:
    """A `ray start --block` in a session of its own: what it starts stays in that session."""

    def __init__(self, args, env, log):
        self.log = open(log, "wb")
        self.proc = subprocess.Popen(
            [RAY, "start", "--block", *args],
            env=env,
            stdout=self.log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )

    def stop(self):
        sid = self.proc.pid
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                pass
        # Whatever of this node's session still runs (its raylet, workers, store).
        deadline = time.monotonic() + 10
        while (left := _pids_of_session(sid)) and time.monotonic() < deadline:
            for pid in left:
                try:
                    os.kill(pid, signal.SIGTERM if time.monotonic() < deadline - 5 else signal.SIGKILL)
                except ProcessLookupError:
                    pass
            time.sleep(0.5)
        for pid in _pids_of_session(sid):
            os.kill(pid, signal.SIGKILL)
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()
        self.log.close()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for(what, check, timeout=90.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if check():
            return
        time.sleep(0.5)
    raise TimeoutError(f"{what} after {timeout:.0f} s")


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    logs = tmp_path_factory.mktemp("ray-logs")
    # Short: Ray's socket paths live under it.
    temp = tempfile.mkdtemp(prefix="mts3r", dir="/tmp")
    port = _free_port()
    address = f"127.0.0.1:{port}"
    saved = {k: os.environ.get(k) for k in ("RAY_AUTH_TOKEN", "RAY_USAGE_STATS_ENABLED")}
    os.environ["RAY_AUTH_TOKEN"] = secrets.token_hex(32)
    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
    env = dict(os.environ)
    common = [
        "--node-ip-address=127.0.0.1",
        "--num-cpus=2",
        "--object-store-memory=150000000",
        "--disable-usage-stats",
    ]
    nodes = []
    try:
        nodes.append(
            Node(
                ["--head", f"--port={port}", "--include-dashboard=false", f"--temp-dir={temp}", *common],
                env,
                logs / "head.log",
            )
        )

        def listening():
            with socket.socket() as s:
                return s.connect_ex(("127.0.0.1", port)) == 0

        _wait_for("the head node's GCS is not listening", listening)
        nodes.append(Node([f"--address={address}", *common], env, logs / "node.log"))
        ray.init(address=address, log_to_driver=False, configure_logging=False)
        _wait_for(
            "two nodes are not alive",
            lambda: sum(n["Alive"] for n in ray.nodes()) == 2,
        )
        yield address
    finally:
        if ray.is_initialized():
            ray.shutdown()
        for n in reversed(nodes):
            n.stop()
        shutil.rmtree(temp, ignore_errors=True)
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _checkpoints(root: pathlib.Path):
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("checkpoint.safetensors"))
    }


def test_the_quick_plan_on_the_cluster_equals_the_local_executor(cluster, cli, tmp_path):
    local, storage = tmp_path / "local", tmp_path / "ray"
    only = ["switching-lds"]
    subprocess.run(
        [cli, "reproduce", "--quick", "--quiet", "--only", *only, "--out", str(local)],
        check=True,
        capture_output=True,
    )
    # The command scripts call, as a driver process of its own.
    o = subprocess.run(
        [sys.executable, "-m", "mts3.ray", "reproduce", "--address", cluster, "--storage", str(storage)]
        + ["--quick", "--only", *only],
        capture_output=True,
        text=True,
    )
    assert o.returncode == 0, o.stderr
    assert "### switching-lds" in o.stdout and "### Ablations" in o.stdout
    progress = [line for line in o.stderr.splitlines() if "runs " in line and " done" in line]
    assert "runs 22/22 done (0 before), 0 running, 0 failed; 44 epochs" in progress[-1], progress
    # Same seed, same numbers: every score, and every checkpoint to the byte.
    assert (storage / "results.json").read_text() == (local / "results.json").read_text()
    assert _checkpoints(storage) == _checkpoints(local)
    assert len(_checkpoints(storage)) == 22
    runs = [json.loads(line) for line in (storage / "plan" / "manifest.jsonl").read_text().splitlines()]
    assert len(runs) == 22
    # A driver started again finds every run finished and trains nothing.
    again = mray.run_plan(storage / "plan", storage, on_progress=None)
    assert (again.done, again.skipped) == (22, 22)


def test_without_shared_storage_the_driver_receives_each_run_folder(cluster, tmp_path):
    plan, storage, ref = tmp_path / "plan", tmp_path / "ray", tmp_path / "ref"
    mray.write_plan(plan, budget="quick", seeds=2, only=["maze2d", "gru", "models"])
    runs = mray.read_plan(plan)
    prog = mray.run_plan(plan, storage, shared_storage=False, on_progress=None)
    assert (prog.done, prog.failed) == (2, 0), prog.failures
    for run in runs:
        config = plan / run.dir / "config.toml"
        _mts3.reproduce_run(run.line, config.read_text(), str(config), str(ref))
        got, want = storage / run.dir, ref / run.dir
        assert (got / "checkpoint.safetensors").read_bytes() == (want / "checkpoint.safetensors").read_bytes()
        assert (got / "eval.json").is_file() and not (got / ".mts3.lock").exists()
        # The node's scratch copy is gone.
        assert not (pathlib.Path(tempfile.gettempdir()) / "mts3-ray" / run.dir).exists()


def test_a_killed_worker_is_retried_and_resumes_to_the_same_bytes(cluster, tmp_path):
    plan, storage, ref = tmp_path / "plan", tmp_path / "ray", tmp_path / "ref"
    mray.write_plan(plan, budget="default", seeds=1, only=["switching-lds", "lstm", "models"])
    (run,) = mray.read_plan(plan)
    assert run.epochs == 10
    config = plan / run.dir / "config.toml"
    # The uninterrupted run, by the same function in this process.
    _mts3.reproduce_run(run.line, config.read_text(), str(config), str(ref))

    result = {}
    driver = threading.Thread(
        target=lambda: result.setdefault("p", mray.run_plan(plan, storage, on_progress=None))
    )
    driver.start()
    folder = storage / run.dir
    metrics = folder / "metrics.csv"

    def two_epochs_done():
        try:
            return len(metrics.read_text().splitlines()) >= 3
        except OSError:
            return False

    try:
        _wait_for("the run did not reach its second epoch", two_epochs_done, timeout=120)
        assert not (folder / "eval.json").exists(), "the run ended before it could be killed"
        victim = int((folder / ".mts3.lock").read_text().strip())
        os.kill(victim, signal.SIGKILL)
    finally:
        driver.join(timeout=300)
    assert not driver.is_alive()
    prog = result["p"]
    assert (prog.done, prog.failed) == (1, 0), prog.failures
    # Another worker finished it, from the killed one's training state.
    assert int((folder / ".mts3.lock").read_text().strip()) != victim
    assert (folder / "checkpoint.safetensors").read_bytes() == (
        ref / run.dir / "checkpoint.safetensors"
    ).read_bytes()
    # Every column but the seconds (elapsed_s, the fifth).
    strip = lambda p: [  # noqa: E731
        line.split(",")[:4] + line.split(",")[5:] for line in p.read_text().splitlines()
    ]
    assert strip(metrics) == strip(ref / run.dir / "metrics.csv")
    training = json.loads((folder / "eval.json").read_text())["training"]
    assert len(training["epochs"]) == 10 and training["stopped_by"] == "epoch_limit"


def test_a_tune_sweep_with_asha_stops_a_bad_trial_early(cluster, tmp_path):
    from ray import tune

    import mts3.ray.tune as mt

    plan = tmp_path / "plan"
    mray.write_plan(plan, budget="quick", seeds=1, only=["switching-lds", "gru", "models"])
    (run,) = mray.read_plan(plan)
    base = plan / run.dir / "config.toml"
    # One trial at a time, the good learning rates first: ASHA compares each later trial at
    # its rungs (1, 2, 4 epochs) with the earlier ones and stops those behind.
    grid = mt.sweep(
        str(base),
        {"train.lr": tune.grid_search([3e-3, 1e-3, 1e-6, 1e-7]), "train.threads": 1},
        max_epochs=8,
        storage_path=str(tmp_path / "tune"),
        name="lr",
        max_concurrent_trials=1,
    )
    assert len(grid) == 4 and not grid.errors
    epochs = {r.config["train.lr"]: int(r.metrics["epochs"]) for r in grid}
    assert epochs[3e-3] == 8, epochs
    assert min(epochs.values()) < 8, f"no trial was stopped early: {epochs}"
    best = grid.get_best_result()
    assert best.config["train.lr"] in (3e-3, 1e-3)
    assert 0.0 <= best.metrics["val_coverage_90"] <= 1.0
    # A trial that ran to its cap left a checkpoint of its run folder (every 5 epochs and at
    # the last).
    full = next(r for r in grid if r.config["train.lr"] == 3e-3)
    with full.checkpoint.as_directory() as d:
        assert (pathlib.Path(d) / "train-state.safetensors").is_file()
        assert len((pathlib.Path(d) / "metrics.csv").read_text().splitlines()) == 1 + 8
    table = mt.summary(grid)
    assert "stopped early" in table and "train.lr" in table


def test_a_trial_whose_training_diverges_is_a_result_not_an_error(cluster, tmp_path):
    import mts3.ray.tune as mt

    plan = tmp_path / "plan"
    mray.write_plan(plan, budget="quick", seeds=1, only=["switching-lds", "mts3", "models"])
    run = mray.read_plan(plan)[0]
    grid = mt.sweep(
        str(plan / run.dir / "config.toml"),
        {"train.lr": 1e6, "train.threads": 1},
        max_epochs=2,
        scheduler=None,
        storage_path=str(tmp_path / "tune"),
        name="diverges",
    )
    (r,) = list(grid)
    assert r.error is None
    assert r.metrics["val_nll"] == float("inf") and "NaN or infinity" in r.metrics["diverged"]
    assert "diverged" in mt.summary(grid)


def test_the_command_line_refuses_a_bad_search_space_in_one_line(tmp_path, capsys):
    from mts3.ray.__main__ import main

    assert main(["sweep", "--config", "x.toml", "--search", "lr", "--max-epochs", "2"]) == 1
    assert "error: --search lr: give KEY=SPACE" in capsys.readouterr().err
    storage = tmp_path / "storage"
    for budgets in (["--quick", "--budget", "full"], ["--full", "--quick"]):
        assert main(["reproduce", "--address", "x", "--storage", str(storage), *budgets]) == 1
        err = capsys.readouterr().err
        assert err.startswith("error: ") and len(err.strip().splitlines()) == 1, err
    # Refused before the cluster or the storage is touched.
    assert not storage.exists()


def test_search_spaces_and_config_keys_are_read_as_written():
    from ray import tune

    import mts3.ray.tune as mt
    from mts3.ray.__main__ import parse_space

    assert parse_space("train.lr=1e-4,3e-4") == ("train.lr", tune.grid_search([1e-4, 3e-4]))
    key, space = parse_space("train.lr=loguniform:1e-4:1e-2")
    assert key == "train.lr" and 1e-4 <= space.sample() <= 1e-2
    assert parse_space("model.latent=choice:8,16")[1].categories == [8, 16]
    for bad in ("train.lr", "train.lr=loguniform:0:1", "train.lr=uniform:2:1"):
        with pytest.raises(ValueError, match="--search"):
            parse_space(bad)
    base = mts3.Config(latent=4, strides=[15], epochs=3).to_toml()
    text = mt.config_with(base, {"train.lr": 1e-3, "model.latent": 8, "batch_size": 5})
    cfg = mts3.Config.from_toml(text).to_dict()
    assert (cfg["train"]["lr"], cfg["model"]["latent"], cfg["train"]["batch_size"]) == (1e-3, 8, 5)
    with pytest.raises(ValueError, match="learning_rate"):
        mt.config_with(base, {"train.learning_rate": 1e-3})
    # A key two sections have must say which.
    with pytest.raises(ValueError, match="say which"):
        mt.config_with(base, {"seed": 1})
