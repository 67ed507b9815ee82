"""The package and the `mts3` program agree: the same checkpoint, the same predictions."""

import numpy as np
import pytest

import mts3
from conftest import run_cli


def test_cli_checkpoint_round_trip(cli_run, tmp_path):
    ck = cli_run / "checkpoint.safetensors"
    m = mts3.Model.load(ck)
    assert (m.obs_dim, m.act_dim, m.kind, m.window) == (2, 2, "mts3", 15)
    assert mts3.Model.load(cli_run).parameters == m.parameters  # a run folder stands for it
    copy = tmp_path / "copy.safetensors"
    m.save(copy)
    again = mts3.Model.load(copy)
    ctx = np.zeros((1, 30, 2), np.float32)
    act = np.zeros((1, 60, 2), np.float32)
    a, b = m.predict(ctx, act), again.predict(ctx, act)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def test_checkpoint_opens_with_safetensors(cli_run, tmp_path):
    st = pytest.importorskip("safetensors.numpy")
    ck = cli_run / "checkpoint.safetensors"
    copy = tmp_path / "copy.safetensors"
    mts3.Model.load(ck).save(copy)
    cli_tensors, py_tensors = st.load_file(str(ck)), st.load_file(str(copy))
    assert cli_tensors, "no tensors in the checkpoint"
    assert sorted(cli_tensors) == sorted(py_tensors)
    for name, t in cli_tensors.items():
        assert t.dtype == py_tensors[name].dtype, name
        np.testing.assert_array_equal(t, py_tensors[name], err_msg=name)
    # The parameters the model counts are tensors of the file.
    n = mts3.Model.load(ck).parameters
    floats = sum(t.size for t in cli_tensors.values() if t.dtype == np.float32)
    assert floats >= n


def test_predict_equals_cli_predict(cli, cli_run, tmp_path):
    m = mts3.Model.load(cli_run)
    obs, act = mts3.simulate("switching-lds", 3, 100, seed=7)
    ctx, plan = obs[:, :20], act[:, :60]
    np.save(tmp_path / "ctx.npy", ctx)
    np.save(tmp_path / "act.npy", plan)
    out = tmp_path / "pred.npz"
    run_cli(
        cli,
        "predict",
        "--checkpoint", str(cli_run),
        "--context", str(tmp_path / "ctx.npy"),
        "--actions", str(tmp_path / "act.npy"),
        "--out", str(out),
    )
    want = np.load(out)
    mean, var = m.predict(ctx, plan)
    assert mean.shape == want["mean"].shape == (3, 41, 2)
    np.testing.assert_allclose(mean, want["mean"], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(var, want["var"], rtol=1e-6, atol=1e-6)
    # float64 inputs are converted once; the numbers are the same.
    mean64, _ = m.predict(ctx.astype(np.float64), plan.astype(np.float64))
    np.testing.assert_array_equal(mean64, mean)
