"""The package on arrays: config, training, prediction, the streaming filter, and errors."""

import logging
import os
import signal
import subprocess
import threading

import numpy as np
import pytest

import mts3
from conftest import TINY, TINY_TOML


def test_config_from_keywords_and_toml(tmp_path):
    cfg = mts3.Config(latent=4, strides=[15], epochs=3)
    d = cfg.to_dict()
    assert d["model"]["latent"] == 4 and d["model"]["strides"] == [15]
    assert d["train"]["epochs"] == 3
    # Sections given whole, for keys of two sections.
    d = mts3.Config(train={"seed": 1}, data={"seed": 2}).to_dict()
    assert (d["train"]["seed"], d["data"]["seed"]) == (1, 2)
    path = tmp_path / "run.toml"
    path.write_text(cfg.to_toml())
    assert mts3.Config.load(path).to_dict() == cfg.to_dict()
    assert cfg.replace(latent=6).to_dict()["model"]["latent"] == 6


@pytest.mark.parametrize(
    "kwargs, words",
    [
        (dict(latnt=4), "unknown key `latnt`"),
        (dict(seed=1), "`seed` is a key of [data] and [train]"),
        (dict(latent=0), "[model] latent = 0"),
        (dict(epochs=-1), "[train] epochs = -1"),
        (dict(strides=[15], seq_len=50), "seq_len = 50 is not a multiple"),
    ],
)
def test_config_refusals_name_the_key(kwargs, words):
    with pytest.raises(ValueError, match=None) as e:
        mts3.Config(**kwargs)
    assert words in str(e.value)


def test_config_file_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        mts3.Config.load(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[model]\nlatnt = 4\n")
    with pytest.raises(ValueError) as e:
        mts3.Config.load(bad)
    assert str(bad) in str(e.value) and "latnt" in str(e.value)


def test_train_predict_shapes(model, data):
    obs, act = data
    assert model.run_dir is not None and os.path.isfile(
        os.path.join(model.run_dir, "checkpoint.safetensors")
    )
    assert "test split" in model.report
    mean, var = model.predict(obs[:3, :30], act[:3, :60])
    assert mean.shape == var.shape == (3, 31, 2) and mean.dtype == np.float32
    assert np.all(var > 0)
    # One sequence without its batch axis.
    m1, _ = model.predict(obs[0, :30], act[0, :60])
    assert m1.shape == (31, 2)
    np.testing.assert_allclose(m1, mean[0], rtol=1e-5, atol=1e-6)


def test_filter_equals_batch_prediction(model, data):
    obs, act = data
    c, t, h = 20, 60, model.window
    mean, var = model.predict(obs[:1, :c], act[:1, :t])
    f = model.filter()
    pushed = 0
    for s in range(t):
        # A window's first step needs the whole window's actions.
        while pushed < min(t, s + h):
            f.push_actions(act[0, pushed])
            pushed += 1
        m, v = f.step(obs[0, s] if s < c else None)
        if s + 1 >= c:
            k = s + 1 - c
            np.testing.assert_allclose(m, mean[0, k], rtol=1e-4, atol=1e-4)
            np.testing.assert_allclose(v, var[0, k], rtol=1e-4, atol=1e-4)
    f.reset()
    f.push_actions(act[0, :h])  # (n, A) at once
    assert f.queued == h


def test_evaluate_returns_scores_and_table(model):
    obs, act = mts3.simulate("switching-lds", 4, 60, seed=3)
    scores = model.evaluate(obs, act, context_steps=30)
    assert (scores["sequences"], scores["context"], scores["horizon"]) == (4, 30, 30)
    assert scores["model"]["pooled"]["rmse_normalized"] > 0
    assert "hold the last observation" in scores["table"]


def test_evaluate_reports_a_diverging_forecast_and_the_calibration(model, data, tmp_path, caplog):
    # The default model is calibrated: its scales are in the dict.
    obs, act = mts3.simulate("switching-lds", 4, 60, seed=3)
    scores = model.evaluate(obs, act, context_steps=30)
    assert scores["diverged"] is None
    assert len(scores["calibration"]["fitted"]["variance_scale"]) == obs.shape[2]
    # A process noise of 1e11 per step leaves the bounds at the first predicted step: scored as
    # a result (every bin ✗), with one warning on the `mts3` logger, not an exception.
    tr_obs, tr_act = data
    with caplog.at_level(logging.WARNING, logger="mts3"):
        noisy = mts3.train(
            mts3.Config(**TINY, noise_init=1e11), tr_obs, tr_act, out_dir=tmp_path / "noisy"
        )
    # Training finished, and its test scoring warned through the logger.
    assert any("left the bounds" in r.getMessage() for r in caplog.records if r.name == "mts3")
    assert "✗" in noisy.report
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="mts3"):
        scores = noisy.evaluate(obs, act, context_steps=30)
    assert "left the bounds" in scores["diverged"], scores["diverged"]
    assert scores["model"]["diverged"]["sequences"] >= 1
    assert "| ✗ |" in scores["table"]
    warned = [r.getMessage() for r in caplog.records if r.name == "mts3" and "left the bounds" in r.getMessage()]
    assert len(warned) == 1, warned


def test_bad_shapes_and_nan_are_value_errors(model, data):
    obs, act = data
    cases = [
        lambda: model.predict(obs[:2, :30, :1], act[:2, :60]),  # channels
        lambda: model.predict(obs[:2, :30], act[:3, :60]),  # batch
        lambda: model.predict(obs[:2, :30], act[:2, :20]),  # fewer actions than context
        lambda: model.predict(obs[:2, :30], act[:2, :59]),  # not whole windows
        lambda: model.predict(obs[:2, :30].ravel(), act[:2, :60]),  # 1-D
        lambda: model.predict("nonsense", act[:2, :60]),
        lambda: model.filter().step(obs[0, 0, :1]),
        lambda: model.filter().push_actions(np.zeros((2, 3))),
        lambda: mts3.train(mts3.Config(**TINY), obs, act[:5]),
        lambda: mts3.train(mts3.Config(**TINY), obs, act[:, :50]),
    ]
    for case in cases:
        with pytest.raises(ValueError):
            case()
    nan = obs[:2, :30].copy()
    nan[1, 4, 0] = np.nan
    with pytest.raises(ValueError, match=r"context_obs: non-finite value NaN at index \[1, 4, 0\]"):
        model.predict(nan, act[:2, :60])
    f = model.filter()
    f.push_actions(act[0, :15])
    with pytest.raises(ValueError, match="non-finite"):
        f.step(np.array([np.inf, 0.0]))
    bad = obs.copy()
    bad[3, 10, 1] = np.nan
    with pytest.raises(ValueError, match=r"obs: non-finite value NaN at index \[3, 10, 1\]"):
        mts3.train(mts3.Config(**TINY), bad, act)


def test_files_are_os_errors(model, tmp_path, data):
    with pytest.raises(FileNotFoundError):
        mts3.Model.load(tmp_path / "none.safetensors")
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="junk.safetensors"):
        mts3.Model.load(junk)
    # A folder that holds a run is refused, as `mts3 train` refuses it.
    obs, act = data
    with pytest.raises(OSError, match="holds"):
        mts3.train(mts3.Config(**TINY), obs, act, out_dir=model.run_dir)


def test_progress_to_callback_and_logging(data, tmp_path, caplog):
    obs, act = data
    seen = []
    mts3.train(mts3.Config(**TINY), obs, act, out_dir=tmp_path / "a", callback=seen.append)
    assert [e["epoch"] for e in seen] == [1, 2] and seen[-1]["is_last"]
    assert {"train_nll", "val_nll", "val_coverage_90", "elapsed_s", "line"} <= set(seen[0])
    assert all(e["grad_norm_max"] >= e["grad_norm_mean"] > 0.0 for e in seen)
    assert all(0.0 <= e["clipped"] <= 1.0 for e in seen)
    assert all(e["lr"] == 3e-3 for e in seen)
    assert all(0.0 <= e["val_coverage_90"] <= 1.0 for e in seen)
    with caplog.at_level(logging.INFO, logger="mts3"):
        mts3.train(mts3.Config(**TINY), obs, act, out_dir=tmp_path / "b")
    lines = [r.getMessage() for r in caplog.records if r.name == "mts3"]
    assert any(line.startswith("epoch 2/2") for line in lines), lines
    assert any(line.startswith("split:") for line in lines), lines


def test_ctrl_c_stops_resumably(data, tmp_path, ctrl_c):
    obs, act = data
    out = tmp_path / "run"

    def interrupt(e):
        if e["epoch"] == 2:
            # To this (the main) thread, so that Python's handler runs before the callback
            # returns; `os.kill` of the process may hand the signal to a worker thread, and
            # then the handler runs whenever the main thread next runs Python.
            signal.raise_signal(signal.SIGINT)

    cfg = mts3.Config(**TINY).replace(epochs=5)
    with pytest.raises(KeyboardInterrupt, match="mts3.resume"):
        mts3.train(cfg, obs, act, out_dir=out, callback=interrupt)
    assert (out / "train-state.safetensors").is_file()
    # Other arrays are not the run's.
    with pytest.raises(OSError, match="changed"):
        mts3.resume(out, obs[:, ::-1].copy(), act)
    seen = []
    m = mts3.resume(out, obs, act, callback=seen.append)
    assert [e["epoch"] for e in seen] == [3, 4, 5]
    assert "of 5" in m.report


def test_an_interrupt_or_error_at_the_last_epoch_is_not_lost(data, tmp_path, ctrl_c):
    obs, act = data

    def at_last(exc):
        def cb(e):
            if e["is_last"]:
                if exc is KeyboardInterrupt:
                    signal.raise_signal(signal.SIGINT)
                else:
                    raise exc("at the last epoch")

        return cb

    cfg = mts3.Config(**TINY).replace(epochs=2)
    with pytest.raises(KeyboardInterrupt, match="after its last epoch"):
        mts3.train(cfg, obs, act, out_dir=tmp_path / "a", callback=at_last(KeyboardInterrupt))
    # The finished run is there to load.
    assert mts3.Model.load(tmp_path / "a").obs_dim == obs.shape[2]
    with pytest.raises(RuntimeError, match="at the last epoch"):
        mts3.train(cfg, obs, act, out_dir=tmp_path / "b", callback=at_last(RuntimeError))


def test_a_ctrl_c_to_another_thread_is_seen(data, tmp_path, ctrl_c):
    obs, act = data

    def interrupt(e):
        # The signal is sent by another thread; Python's handler runs on the main thread.
        if e["epoch"] == 1:
            t = threading.Thread(target=os.kill, args=(os.getpid(), signal.SIGINT))
            t.start()
            t.join()

    cfg = mts3.Config(**TINY).replace(epochs=2)
    with pytest.raises(KeyboardInterrupt):
        mts3.train(cfg, obs, act, out_dir=tmp_path / "run", callback=interrupt)


def test_callback_errors_propagate(data, tmp_path):
    obs, act = data

    def boom(e):
        raise RuntimeError("from the callback")

    with pytest.raises(RuntimeError, match="from the callback"):
        mts3.train(mts3.Config(**TINY), obs, act, out_dir=tmp_path / "r", callback=boom)


def test_short_training_beats_hold_last(tmp_path):
    obs, act = mts3.simulate("switching-lds", 40, 300, seed=0)
    cfg = mts3.Config(
        latent=16, strides=[15], seq_len=60, window_stride=15, batch_size=32, lr=1e-2, test=0
    )
    m = mts3.train(cfg, obs, act, epochs=15, out_dir=tmp_path / "run")
    fresh_obs, fresh_act = mts3.simulate("switching-lds", 16, 60, seed=1)
    s = m.evaluate(fresh_obs, fresh_act)
    model_rmse = s["model"]["pooled"]["rmse_normalized"]
    hold = s["hold_last"]["pooled"]["rmse_normalized"]
    assert model_rmse < 0.8 * hold, (model_rmse, hold)


def test_a_config_with_its_own_data_trains_as_mts3_train_does(tmp_path, cli):
    """`mts3.train(config)` without arrays trains on the config's [data], as `mts3 train
    --config` does: the same checkpoint bytes."""
    cfg_file = tmp_path / "tiny.toml"
    cfg_file.write_text(TINY_TOML)
    m = mts3.train(mts3.Config.load(cfg_file), out_dir=tmp_path / "py")
    assert m.kind == "mts3"
    subprocess.run(
        [cli, "train", "--quiet", "--config", str(cfg_file), "--out", str(tmp_path / "cli")],
        check=True,
        capture_output=True,
    )
    py_ck = (tmp_path / "py" / "checkpoint.safetensors").read_bytes()
    assert py_ck == (tmp_path / "cli" / "checkpoint.safetensors").read_bytes()
    with pytest.raises(ValueError, match="obs and act: give both"):
        mts3.train(mts3.Config.load(cfg_file), np.zeros((2, 10, 2), np.float32))
    with pytest.raises(ValueError, match="names a simulator or a path"):
        mts3.train(mts3.Config(**TINY), out_dir=tmp_path / "none")
    with pytest.raises(ValueError, match="val: only with obs and act"):
        pair = (np.zeros((2, 10, 2), np.float32),) * 2
        mts3.train(mts3.Config.load(cfg_file), val=pair, out_dir=tmp_path / "v")
    # Refused before anything is written.
    assert not (tmp_path / "none").exists() and not (tmp_path / "v").exists()
