"""Shared fixtures: small simulated data, a tiny config, a model trained once per session, and
the `mts3` program of the workspace for the tests that compare with it."""

import os
import pathlib
import shutil
import signal
import subprocess

import numpy as np
import pytest

import mts3

ROOT = pathlib.Path(__file__).resolve().parents[3]

# A model small enough to train in a fraction of a second (as crates/mts3/tests/library.rs).
TINY = dict(
    latent=4,
    strides=[15],
    encoder_hidden=8,
    control_hidden=8,
    abstract_hidden=8,
    decoder_hidden=8,
    seq_len=60,
    validation=0.2,
    test=0.2,
    epochs=2,
    batch_size=8,
    bin_width=10,
)

TINY_TOML = """
[data]
simulator = "switching-lds"
trajectories = 10
trajectory_steps = 200
seq_len = 60
validation = 0.2
test = 0.2

[model]
latent = 4
strides = [15]
encoder_hidden = 8
control_hidden = 8
abstract_hidden = 8
decoder_hidden = 8

[train]
epochs = 2
batch_size = 8

[eval]
bin_width = 10
"""


@pytest.fixture(scope="session")
def data():
    """Ten switching-LDS trajectories of 201 states (200 actions)."""
    return mts3.simulate("switching-lds", 10, 200, seed=0)


@pytest.fixture(scope="session")
def model(data, tmp_path_factory):
    obs, act = data
    out = tmp_path_factory.mktemp("run") / "tiny"
    return mts3.train(mts3.Config(**TINY), obs, act, out_dir=out)


def _cli():
    """The `mts3` program: $MTS3_BIN, or the workspace's debug build."""
    exe = os.environ.get("MTS3_BIN") or str(ROOT / "target" / "debug" / "mts3")
    if os.path.isfile(exe) and os.access(exe, os.X_OK):
        return exe
    return shutil.which("mts3")


@pytest.fixture(scope="session")
def cli():
    exe = _cli()
    if exe is None:
        why = "SKIPPED: no `mts3` program (build it with `cargo build -p mts3-cli`, or set MTS3_BIN)"
        if os.environ.get("MTS3_REQUIRE_CLI"):
            pytest.fail(why + "; MTS3_REQUIRE_CLI is set")
        print(why)
        pytest.skip(why)
    return exe


@pytest.fixture(scope="session")
def cli_run(cli, tmp_path_factory):
    """A run folder trained by `mts3 train` on the tiny config."""
    base = tmp_path_factory.mktemp("cli")
    cfg = base / "tiny.toml"
    cfg.write_text(TINY_TOML)
    out = base / "run"
    subprocess.run(
        [cli, "train", "--config", str(cfg), "--out", str(out), "--quiet"],
        check=True,
        capture_output=True,
        text=True,
    )
    return out


def run_cli(cli, *args):
    return subprocess.run([cli, *args], check=True, capture_output=True, text=True)


@pytest.fixture
def rng():
    return np.random.default_rng(0)


@pytest.fixture
def ctrl_c():
    """Python's own SIGINT handler (``KeyboardInterrupt``) for the test. A Python started in
    the background by a non-interactive shell (``bash .ci/run &``) inherits SIGINT ignored and
    installs none, and then a simulated Ctrl-C does nothing."""
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, old)

