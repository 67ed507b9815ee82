"""Bad input at every door of the package: shapes, dtypes, NaN and infinity, huge sizes, bad
paths, an interrupted training and a corrupted checkpoint.

The rules each case holds to (docs/run-folders.md, crates/python/src/error.rs): the error is a
``ValueError`` (the caller's input or config, a file's content included) or an ``OSError`` (a file
or folder), with the one-line message the ``mts3`` program prints, naming the argument, key or
file; never a ``PanicException``, an abort or a silent NaN; and a failed call leaves every file
on disk as it was (``refused`` compares the names and bytes of each folder before and after).
"""

import contextlib
import json
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import mts3
from conftest import TINY


def snapshot(*roots):
    """Every file and folder under ``roots``: its path, and its bytes for a file."""
    out = {}
    for root in roots:
        root = pathlib.Path(root)
        if not root.exists():
            out[str(root)] = "absent"
            continue
        for p in sorted([root, *root.rglob("*")]):
            out[str(p)] = p.read_bytes() if p.is_file() else "folder"
    return out


@contextlib.contextmanager
def refused(exc, *words, unchanged=()):
    """The block raises ``exc`` (a ``PanicException`` is a ``BaseException`` and is not
    caught) with a one-line message holding each of ``words``; the folders ``unchanged`` hold
    the same names and bytes afterwards."""
    before = snapshot(*unchanged)
    with pytest.raises(exc) as e:
        yield e
    msg = str(e.value)
    assert "\n" not in msg, msg
    for w in words:
        assert str(w) in msg, (w, msg)
    assert snapshot(*unchanged) == before, "a refused call changed files"


@pytest.fixture(scope="module")
def stopped(data, tmp_path_factory):
    """A run of 4 epochs stopped by Ctrl-C after its second, as ``(folder, config)``."""
    obs, act = data
    out = tmp_path_factory.mktemp("stopped") / "run"
    cfg = mts3.Config(**TINY).replace(epochs=4)

    def interrupt(e):
        if e["epoch"] == 2:
            signal.raise_signal(signal.SIGINT)

    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            mts3.train(cfg, obs, act, out_dir=out, callback=interrupt)
    finally:
        signal.signal(signal.SIGINT, old)
    return out, cfg


def copy_of(run, tmp_path):
    dst = tmp_path / "copy"
    shutil.copytree(run, dst)
    return dst


# --- shapes -------------------------------------------------------------------------------

OBS_CH = "(batch, time, 2)"


def _shape_cases():
    z = np.zeros
    c, a = z((2, 30, 2), np.float32), z((2, 60, 2), np.float32)
    return {
        "predict 4-D": (lambda m: m.predict(c[None], a), "context_obs", "(1, 2, 30, 2)"),
        "predict 1-D": (lambda m: m.predict(c.ravel(), a), "context_obs", "(120,)"),
        "predict scalar": (lambda m: m.predict(1.0, a), "context_obs", OBS_CH),
        "predict no steps": (lambda m: m.predict(c[:, :0], a), "context_obs", "(2, 0, 2)"),
        "predict no batch": (lambda m: m.predict(c[:0], a[:0]), "context_obs", "(0, 30, 2)"),
        "predict no channels": (lambda m: m.predict(c[..., :0], a), "context_obs", "(2, 30, 0)"),
        "predict channels": (lambda m: m.predict(z((2, 30, 3)), a), "context_obs", "(2, 30, 3)"),
        "predict batches": (lambda m: m.predict(c, a[:1]), "actions: 1 sequences", "has 2"),
        "predict short plan": (lambda m: m.predict(c, a[:, :20]), "actions: 20 steps", "30"),
        "predict part window": (lambda m: m.predict(c, a[:, :59]), "59", "multiple"),
        "predict no actions": (lambda m: m.predict(c, a[:, :0]), "actions", "(2, 0, 2)"),
        "evaluate no steps": (lambda m: m.evaluate(z((2, 0, 2)), a), "obs", "(2, 0, 2)"),
        "evaluate batches": (lambda m: m.evaluate(z((2, 61, 2)), a[:1]), "act: 1 sequences", ""),
        "evaluate steps": (lambda m: m.evaluate(z((2, 61, 2)), a[:, :30]), "act: 30 steps", "61"),
        "filter step 2-D": (lambda m: m.filter().step(z((1, 2))), "obs: expected shape (2,)", ""),
        "filter push 3-D": (lambda m: m.filter().push_actions(a), "actions: expected shape", ""),
    }


@pytest.mark.parametrize("case", list(_shape_cases()))
def test_bad_shapes_of_a_model_are_value_errors(model, case, tmp_path):
    call, *words = _shape_cases()[case]
    with refused(ValueError, *words, unchanged=[model.run_dir]):
        call(model)


def _train_shape_cases():
    obs = np.zeros((10, 61, 2), np.float32)
    act = np.zeros((10, 60, 2), np.float32)
    return {
        "2-D": ((obs[0], act[0]), "obs: expected an array of shape", "(61, 2)"),
        "no trajectories": ((obs[:0], act[:0]), "obs", "(0, 61, 2)"),
        "no obs channels": ((obs[..., :0], act), "obs", "(10, 61, 0)"),
        "no action channels": ((obs, act[..., :0]), "act", "(10, 60, 0)"),
        "one state": ((obs[:, :1], act[:, :1]), "obs: trajectories of 1 state", ""),
        "trajectories": ((obs, act[:3]), "act: 3 trajectories, but obs has 10", ""),
        "steps": ((obs, act[:, :50]), "act: 50 steps of actions for 61 states", ""),
    }


@pytest.mark.parametrize("case", list(_train_shape_cases()))
def test_bad_shapes_of_training_are_refused_before_a_file_is_written(case, tmp_path):
    (obs, act), *words = _train_shape_cases()[case]
    out = tmp_path / "run"
    with refused(ValueError, *words, unchanged=[tmp_path]):
        mts3.train(mts3.Config(**TINY), obs, act, out_dir=out)
    assert not out.exists()


def test_bad_validation_arrays(data, tmp_path):
    obs, act = data
    cfg = mts3.Config(**TINY)
    with refused(ValueError, "val: expected a pair", unchanged=[tmp_path]):
        mts3.train(cfg, obs, act, val=obs, out_dir=tmp_path / "r")
    with refused(ValueError, "val: 1 observation and 2 action channels", unchanged=[tmp_path]):
        mts3.train(cfg, obs, act, val=(obs[:2, :, :1], act[:2]), out_dir=tmp_path / "r")


# --- dtypes -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "convert, words",
    [
        # NumPy's cast would keep the real part, parse the strings, count the nanoseconds.
        (lambda x: x.astype(np.complex64) + 1j, "an array of complex64"),
        (lambda x: x.astype(str), "an array of <U"),
        (lambda x: x.astype("S12"), "an array of |S12"),
        (lambda x: x.astype("datetime64[ns]"), "an array of datetime64[ns]"),
        (lambda x: [[[1.0, 2.0]], [[1.0]]], "not an array of numbers"),
        (lambda x: [[["a", "b"]]], "an array of <U1"),
        (lambda x: np.full(x.shape, 1e39), "beyond the range of float32"),
    ],
)
def test_bad_dtypes_are_value_errors(model, data, convert, words, tmp_path):
    obs, act = data
    c, a = obs[:2, :30], act[:2, :60]
    with refused(ValueError, "context_obs", words, unchanged=[model.run_dir]):
        model.predict(convert(c), a)
    with refused(ValueError, "obs", words, unchanged=[tmp_path]):
        mts3.train(mts3.Config(**TINY), convert(obs), act, out_dir=tmp_path / "r")
    f = model.filter()
    f.push_actions(act[0, :15])
    with refused(ValueError, "obs", words):
        f.step(convert(obs[0, 0]))


def test_numbers_of_other_dtypes_are_read_as_float32(model, data):
    """Booleans, integers (exact up to 2**24), float16/float64, lists and strided views are
    numbers: converted once, the same prediction as their float32 values."""
    obs, act = data
    c = np.round(obs[:2, :30] * 4).astype(np.float32)
    a = act[:2, :60]
    want, _ = model.predict(c, a)
    for other in (c.astype(np.int64), c.astype(np.int16), c.astype(np.float64), c.tolist()):
        np.testing.assert_array_equal(model.predict(other, a)[0], want)
    wide = np.repeat(c, 2, axis=1)[:, ::2]  # not contiguous
    np.testing.assert_array_equal(model.predict(wide, a)[0], want)


# --- NaN and infinity ---------------------------------------------------------------------


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_values_are_refused_by_index(model, data, bad, tmp_path):
    obs, act = data
    word = {"nan": "NaN", "inf": "inf", "-inf": "-inf"}[str(bad)]
    c, a = obs[:2, :30].copy(), act[:2, :60].copy()
    c[1, 7, 1] = bad
    with refused(ValueError, f"context_obs: non-finite value {word} at index [1, 7, 1]"):
        model.predict(c, act[:2, :60])
    a[0, 45, 0] = bad
    with refused(ValueError, f"actions: non-finite value {word} at index [0, 45, 0]"):
        model.predict(obs[:2, :30], a)
    e_obs, e_act = obs[:3, :61].copy(), act[:3, :60].copy()
    e_act[2, 3, 1] = bad
    with refused(ValueError, f"act: non-finite value {word} at index [2, 3, 1]"):
        model.evaluate(e_obs, e_act)
    t_obs, t_act = obs.copy(), act.copy()
    t_act[9, 199, 1] = bad
    msg = f"act: non-finite value {word} at index [9, 199, 1]"
    with refused(ValueError, msg, unchanged=[tmp_path]):
        mts3.train(mts3.Config(**TINY), t_obs, t_act, out_dir=tmp_path / "r")
    v_obs = obs[:2].copy()
    v_obs[0, 0, 0] = bad
    msg = f"val[0]: non-finite value {word} at index [0, 0, 0]"
    with refused(ValueError, msg, unchanged=[tmp_path]):
        mts3.train(mts3.Config(**TINY), obs, act, val=(v_obs, act[:2]), out_dir=tmp_path / "r")
    # The filter: refused, and nothing of the refused call is kept.
    f = model.filter()
    with refused(ValueError, f"actions: non-finite value {word} at index [3, 0]"):
        f.push_actions(np.where(np.arange(15)[:, None] == 3, bad, act[0, :15]))
    assert f.queued == 0
    f.push_actions(act[0, :15])
    with refused(ValueError, f"obs: non-finite value {word} at index [1]"):
        f.step(np.array([0.0, bad]))
    assert f.queued == 15
    m, v = f.step(obs[0, 0])
    assert np.all(np.isfinite(m)) and np.all(v > 0)


def test_implausible_values_are_refused_as_mts3_predict_refuses_them(model, data):
    """A value a million training standard deviations off is a unit mistake: refused by index,
    as ``mts3 predict`` refuses it, before the model runs. Without the check the filter answered
    1e30 with means of 1e28 and carried them into every later step."""
    obs, act = data
    far = "training standard deviations from the channel's mean"
    c = obs[:2, :30].copy()
    c[1, 2, 0] = 1e30
    with refused(ValueError, "context_obs: value 1e30 at index [1, 2, 0]", far):
        model.predict(c, act[:2, :60])
    a = act[:2, :60].copy()
    a[0, 50, 1] = -1e12
    with refused(ValueError, "actions: value -1e12 at index [0, 50, 1]", far):
        model.predict(obs[:2, :30], a)
    f = model.filter()
    with refused(ValueError, "actions: value 1e30 at index [2, 1]", far):
        f.push_actions(np.where(np.arange(15)[:, None] == 2, [0.0, 1e30], act[0, :15]))
    assert f.queued == 0
    f.push_actions(act[0, :15])
    with refused(ValueError, "obs: value 1e30 at index [0]", far):
        f.step(np.array([1e30, 0.0]))
    m, _ = f.step(obs[0, 0])
    assert f.queued == 14 and np.all(np.abs(m) < 1e3), m


@pytest.mark.parametrize(
    "kwargs, words",
    [
        (dict(lr=float("nan")), "[train] lr = nan: must be finite and positive"),
        (dict(lr=float("inf")), "[train] lr = inf"),
        (dict(noise_init=float("inf")), "noise_init"),
        (dict(rate_hz=float("nan")), "[data] rate_hz = NaN"),
        (dict(lr=np.float64("nan")), "[train] lr = nan"),
    ],
)
def test_non_finite_config_values_name_their_key(kwargs, words):
    # Beside the tiny config's other keys: the message names the bad key, not one that only
    # fails beside the defaults of the others.
    with refused(ValueError, words):
        mts3.Config(**TINY, **kwargs)


def test_non_finite_arguments_of_train_and_toml(data, tmp_path):
    obs, act = data
    for b in (float("nan"), float("inf"), -1.0):
        with refused(ValueError, "time_budget_s", "must be positive", unchanged=[tmp_path]):
            mts3.train(mts3.Config(**TINY), obs, act, time_budget_s=b, out_dir=tmp_path / "r")
    with refused(ValueError, "[train] lr = nan"):
        mts3.Config.from_toml("[train]\nlr = nan\n")


def test_a_wrongly_typed_config_value_is_one_line_naming_the_key():
    # Without a line number: the text the keywords became is not the caller's.
    for kwargs, words in [
        (dict(latent="four"), ("latent", 'string "four"')),
        (dict(TINY, lr="fast"), ("[train] lr", 'string "fast"')),
    ]:
        with refused(ValueError, *words) as e:
            mts3.Config(**kwargs)
        assert "(line" not in str(e.value), e.value


# --- huge sizes ---------------------------------------------------------------------------

# Each call in a child whose address space is capped at 4 GiB: if one ever tries to allocate
# what it asks for, the child aborts in the allocator (not this test process) and the test
# says which call did. A refusal is counted before anything is allocated: well under a second.
HUGE = r"""
import json, resource, sys, time
resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30))
sys.path.insert(0, sys.argv[1])
import numpy as np, mts3
from conftest import TINY
obs, act = mts3.simulate("switching-lds", 4, 60, seed=0)
cases = {
    "simulate 10**6 x 10**7": lambda: mts3.simulate("switching-lds", 10**6, 10**7),
    "simulate 2**40 x 2**40": lambda: mts3.simulate("switching-lds", 2**40, 2**40),
    "simulate 1 x 2**64-1": lambda: mts3.simulate("switching-lds", 1, 2**64 - 1),
    "config seq_len": lambda: mts3.Config(**{**TINY, "seq_len": 15 * 10**12}),
    "config latent": lambda: mts3.Config(**{**TINY, "latent": 10**6}),
    "config encoder_hidden": lambda: mts3.Config(**{**TINY, "encoder_hidden": 10**9}),
    "config trajectories": lambda: mts3.Config(
        simulator="switching-lds", trajectories=10**9, trajectory_steps=10**6),
    "train seq_len": lambda: mts3.train(
        mts3.Config(**{**TINY, "seq_len": 15 * 10**9}), obs, act, out_dir=sys.argv[2]),
    "filter queue": lambda: mts3.Model.load(sys.argv[3]).filter().push_actions(
        np.zeros((10**7, 2), np.float32)),
}
for name, call in cases.items():
    t = time.monotonic()
    try:
        call()
        out = {"type": None}
    except Exception as e:
        out = {"type": type(e).__name__, "msg": str(e)}
    out["s"] = time.monotonic() - t
    print(json.dumps({"case": name, **out}), flush=True)
"""

HUGE_WANT = {
    "simulate 10**6 x 10**7": "steps = 10000000: simulate: 1000000 trajectories",
    "simulate 2**40 x 2**40": "trajectories = 1099511627776",
    "simulate 1 x 2**64-1": "steps = 18446744073709551615",
    "config seq_len": "[data] seq_len = 15000000000000: training",
    "config latent": "latent = 1000000",
    "config encoder_hidden": "encoder_hidden = 1000000000",
    "config trajectories": "[data] trajectories = 1000000000: the simulated data",
    "train seq_len": "[data] seq_len = 15000000000",
    "filter queue": "20000000 action values overflow the queue",
}


def test_huge_sizes_are_refused_quickly_without_allocating(model, tmp_path):
    tests = pathlib.Path(__file__).resolve().parent
    out = tmp_path / "run"
    r = subprocess.run(
        [sys.executable, "-c", HUGE, str(tests), str(out), str(model.run_dir)],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "RUST_BACKTRACE": "0"},
    )
    seen = [json.loads(line) for line in r.stdout.splitlines() if line.startswith("{")]
    done = [s["case"] for s in seen]
    assert r.returncode == 0, f"the child died (rc {r.returncode}) after {done}: {r.stderr[-2000:]}"
    assert done == list(HUGE_WANT)
    for s in seen:
        assert s["type"] == "ValueError", s
        assert HUGE_WANT[s["case"]] in s["msg"], s
        assert "\n" not in s["msg"]
        assert s["s"] < 5.0, s
    assert not out.exists()


@pytest.mark.parametrize(
    "call, words",
    [
        (lambda m, d: mts3.simulate("switching-lds", -1, 10), "trajectories = -1"),
        (lambda m, d: mts3.simulate("switching-lds", 2, 2**64), "steps = 18446744073709551616"),
        (lambda m, d: mts3.simulate("switching-lds", 2, 10, seed=-3), "seed = -3"),
        (lambda m, d: mts3.train(mts3.Config(**TINY), *d, epochs=-1), "epochs = -1"),
        (lambda m, d: mts3.train(mts3.Config(**TINY), *d, epochs=2**64), "epochs = 1844674"),
        (lambda m, d: m.evaluate(*d, context_steps=-1), "context_steps = -1"),
        (lambda m, d: m.evaluate(*d, bin_width=-5), "bin_width = -5"),
        (lambda m, d: m.context_steps(-5), "steps = -5"),
    ],
)
def test_counts_out_of_range_are_value_errors_naming_the_argument(model, data, call, words):
    # PyO3's own conversion would raise an `OverflowError` without the argument's name.
    with refused(ValueError, words, "must be a whole number", unchanged=[model.run_dir]):
        call(model, data)


def test_counts_of_another_type_are_type_errors(model, data):
    with refused(TypeError, "argument 'epochs': expected an int, got str"):
        mts3.train(mts3.Config(**TINY), *data, epochs="3")
    with refused(TypeError, "argument 'steps': expected an int, got float"):
        mts3.simulate("switching-lds", 2, 10.5)


# --- bad paths ----------------------------------------------------------------------------


def test_bad_paths_for_files(model, tmp_path):
    (tmp_path / "a_file").write_text("mine")
    (tmp_path / "a_folder").mkdir()
    binary = tmp_path / "binary.toml"
    binary.write_bytes(bytes(range(256)))
    keep = [tmp_path]
    missing = tmp_path / "missing.safetensors"
    with refused(FileNotFoundError, missing, unchanged=keep):
        mts3.Model.load(missing)
    # A folder stands for its checkpoint: the message names the file it looked for.
    wanted = tmp_path / "a_folder" / "checkpoint.safetensors"
    with refused(FileNotFoundError, wanted, unchanged=keep):
        mts3.Model.load(tmp_path / "a_folder")
    with refused(OSError, tmp_path / "a_folder", "Is a directory", unchanged=keep):
        mts3.Config.load(tmp_path / "a_folder")
    with refused(ValueError, binary, "valid UTF-8", unchanged=keep):
        mts3.Config.load(binary)
    with refused(ValueError, "NUL", unchanged=keep):
        mts3.Config.load("bad\0name.toml")
    with refused(FileNotFoundError, tmp_path / "no" / "m.safetensors", unchanged=keep):
        model.save(tmp_path / "no" / "m.safetensors")
    with refused(OSError, "Not a directory", unchanged=keep):
        model.save(tmp_path / "a_file" / "m.safetensors")
    with refused(OSError, "Is a directory", unchanged=keep):
        model.save(tmp_path / "a_folder")


def test_bad_paths_for_run_folders(model, data, tmp_path):
    obs, act = data
    cfg = mts3.Config(**TINY)
    (tmp_path / "a_file").write_text("mine")
    keep = [tmp_path, model.run_dir]
    with refused(FileExistsError, tmp_path / "a_file", unchanged=keep):
        mts3.train(cfg, obs, act, out_dir=tmp_path / "a_file")
    with refused(OSError, tmp_path / "a_file" / "run", "Not a directory", unchanged=keep):
        mts3.train(cfg, obs, act, out_dir=tmp_path / "a_file" / "run")
    with refused(OSError, "holds a finished run", unchanged=keep):
        mts3.train(cfg, obs, act, out_dir=model.run_dir)
    with refused(FileNotFoundError, tmp_path / "none" / "config.toml", unchanged=keep):
        mts3.resume(tmp_path / "none", obs, act)
    with refused(OSError, "Not a directory", unchanged=keep):
        mts3.resume(tmp_path / "a_file", obs, act)
    with refused(OSError, "holds a finished run: nothing to resume", unchanged=keep):
        mts3.resume(model.run_dir, obs, act)


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only folder")
def test_an_unwritable_out_dir_is_a_permission_error(model, data, tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        with refused(PermissionError, locked / "run", unchanged=[tmp_path]):
            mts3.train(mts3.Config(**TINY), *data, out_dir=locked / "run")
        with refused(PermissionError, unchanged=[tmp_path]):
            model.save(locked / "m.safetensors")
    finally:
        locked.chmod(0o700)


def test_a_users_files_in_the_out_dir_are_kept(data, tmp_path):
    obs, act = data
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("my notes")
    with refused(ValueError, "act", unchanged=[tmp_path]):
        mts3.train(mts3.Config(**TINY), obs, act[:3], out_dir=out)
    mts3.train(mts3.Config(**TINY), obs, act, out_dir=out)
    assert (out / "notes.txt").read_text() == "my notes"
    assert (out / "eval.json").is_file()


# --- an interrupted training --------------------------------------------------------------


def test_an_interrupted_run_refuses_what_would_lose_it_and_resumes_to_an_uninterrupted_run(
    stopped, data, tmp_path, ctrl_c
):
    obs, act = data
    run, cfg = stopped
    run = copy_of(run, tmp_path)
    assert (run / "train-state.safetensors").is_file() and not (run / "eval.json").exists()
    keep = [run]
    # Training it again would replace it: refused, naming the way on.
    with refused(OSError, "holds a run stopped after 2 epochs", "resume", unchanged=keep):
        mts3.train(cfg, obs, act, out_dir=run)
    # Other data, other shapes, NaN: refused before the folder is touched.
    with refused(OSError, "changed since the run started", unchanged=keep):
        mts3.resume(run, obs[:, ::-1].copy(), act)
    with refused(ValueError, "act: 3 trajectories", unchanged=keep):
        mts3.resume(run, obs, act[:3])
    nan = obs.copy()
    nan[0, 0, 0] = np.nan
    with refused(ValueError, "obs: non-finite value NaN", unchanged=keep):
        mts3.resume(run, nan, act)
    # The best model so far is readable meanwhile.
    assert mts3.Model.load(run).obs_dim == 2
    seen = []
    resumed = mts3.resume(run, obs, act, callback=seen.append)
    assert [e["epoch"] for e in seen] == [3, 4]
    whole = mts3.train(cfg, obs, act, out_dir=tmp_path / "whole")
    assert (run / "checkpoint.safetensors").read_bytes() == (
        tmp_path / "whole" / "checkpoint.safetensors"
    ).read_bytes()
    ctx, plan = obs[:2, :30], act[:2, :60]
    np.testing.assert_array_equal(resumed.predict(ctx, plan)[0], whole.predict(ctx, plan)[0])


def test_a_keyboard_interrupt_raised_by_the_callback_stops_resumably(data, tmp_path):
    obs, act = data
    cfg = mts3.Config(**TINY).replace(epochs=3)

    def interrupt(e):
        if e["epoch"] == 1:
            raise KeyboardInterrupt

    with refused(KeyboardInterrupt, "training stopped after 1 epochs", "mts3.resume"):
        mts3.train(cfg, obs, act, out_dir=tmp_path / "run", callback=interrupt)
    seen = []
    mts3.resume(tmp_path / "run", obs, act, callback=seen.append)
    assert [e["epoch"] for e in seen] == [2, 3]


# --- a corrupted checkpoint ---------------------------------------------------------------


def _flip(b, at):
    b = bytearray(b)
    b[at] ^= 0x10
    return bytes(b)


def _corruptions(ck):
    header = int.from_bytes(ck[:8], "little")
    return {
        "empty": b"",
        "7 bytes": ck[:7],
        "header length only": ck[:8],
        "half": ck[: len(ck) // 2],
        "last byte gone": ck[:-1],
        "a byte more": ck + b"\0",
        "header length 2**64-1": (2**64 - 1).to_bytes(8, "little") + ck[8:],
        "a flip in the header": _flip(ck, 8 + header // 2),
        "a flip in the first tensor": _flip(ck, 8 + header + 5),
        "a flip in the last byte": _flip(ck, len(ck) - 1),
    }


def test_a_corrupted_checkpoint_is_a_value_error_naming_the_file(model, tmp_path):
    ck = (pathlib.Path(model.run_dir) / "checkpoint.safetensors").read_bytes()
    for name, body in _corruptions(ck).items():
        path = tmp_path / f"{name.replace(' ', '_')}.safetensors"
        path.write_bytes(body)
        with refused(ValueError, f"checkpoint {path}: ", unchanged=[tmp_path]):
            mts3.Model.load(path)


def test_a_file_that_is_no_checkpoint_is_a_value_error_naming_it(model, stopped, tmp_path):
    st = pytest.importorskip("safetensors.numpy")
    run, _ = stopped
    np.save(tmp_path / "a.npy", np.zeros((3, 2), np.float32))
    st.save_file({"w": np.zeros((2, 2), np.float32)}, str(tmp_path / "other.safetensors"))
    cases = {
        pathlib.Path(model.run_dir) / "config.toml": "not a readable safetensors file",
        pathlib.Path(model.run_dir) / "eval.json": "not a readable safetensors file",
        run / "train-state.safetensors": "a training state",
        tmp_path / "a.npy": "not a readable safetensors file",
        tmp_path / "other.safetensors": "not an mts3-checkpoint file",
    }
    for path, words in cases.items():
        keep = [tmp_path, model.run_dir, run]
        with refused(ValueError, f"checkpoint {path}: ", words, unchanged=keep):
            mts3.Model.load(path)


def test_a_run_folder_with_a_corrupted_checkpoint_names_the_file(model, tmp_path):
    run = copy_of(model.run_dir, tmp_path)
    ck = run / "checkpoint.safetensors"
    ck.write_bytes(ck.read_bytes()[:100])
    with refused(ValueError, f"checkpoint {ck}: ", unchanged=[run]):
        mts3.Model.load(run)


@pytest.mark.parametrize("damage", ["truncated", "bit-flipped", "emptied"])
def test_resuming_from_a_corrupted_training_state_changes_nothing(stopped, data, damage, tmp_path):
    obs, act = data
    run = copy_of(stopped[0], tmp_path)
    state = run / "train-state.safetensors"
    good = state.read_bytes()
    bad = {
        "truncated": good[: len(good) // 2],
        "bit-flipped": _flip(good, len(good) - 10),
        "emptied": b"",
    }
    state.write_bytes(bad[damage])
    with refused(ValueError, f"checkpoint {state}: ", unchanged=[run]):
        mts3.resume(run, obs, act)


def test_resuming_with_a_corrupted_config_names_it(stopped, data, tmp_path):
    obs, act = data
    run = copy_of(stopped[0], tmp_path)
    config = run / "config.toml"
    config.write_text(config.read_text() + "\n[[[broken\n")
    with refused(ValueError, f"config {config}: ", "(line ", unchanged=[run]):
        mts3.resume(run, obs, act)
    config.write_bytes(b"\xff\xfe not text")
    with refused(ValueError, config, "valid UTF-8", unchanged=[run]):
        mts3.resume(run, obs, act)
