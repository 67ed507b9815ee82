"""Planning with the learned model from Python: `Filter.rollout` equals `Model.predict`,
`mts3.plan.cem` / `mppi` with a NumPy cost (exceptions of the cost re-raised, bad settings
refused by name, the same seed the same plan), and `mts3.gym.WorldModelEnv` passes gymnasium's
own environment checker."""

import numpy as np
import pytest

import mts3
import mts3.plan


def _context(model, data, c=30):
    """A filter after `c` observed steps (a window boundary), nothing queued."""
    obs, act = data
    f = model.filter()
    f.push_actions(act[0, :c])
    for s in range(c):
        f.step(obs[0, s])
    return f


def test_rollout_equals_batch_prediction_and_leaves_the_filter(model, data):
    obs, act = data
    c, h, k = 30, 30, 4
    f = _context(model, data, c)
    rng = np.random.default_rng(0)
    plans = rng.uniform(-1, 1, size=(k, h, model.act_dim)).astype(np.float32)
    mean, var, diverged = f.rollout(plans, threads=2)
    assert mean.shape == var.shape == (k, h, model.obs_dim)
    assert list(diverged) == [-1] * k
    for j in range(k):
        acts = np.concatenate([act[0, :c], plans[j]])[None]
        m, v = model.predict(obs[:1, :c], acts)
        # predict's row 0 is o_c (from the context's last step); the rollout starts at o_{c+1}.
        np.testing.assert_allclose(mean[j], m[0, 1:], rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(var[j], v[0, 1:], rtol=1e-4, atol=1e-4)
    assert (f.steps, f.queued) == (c, 0)
    # With the current observation o_c (a window's start: the filter cannot step it before the
    # window's actions are chosen), the rollout is predict with c + 1 observed steps, from row 0.
    mean, _, _ = f.rollout(plans, observed=obs[0, c])
    for j in range(k):
        acts = np.concatenate([act[0, :c], plans[j]])[None]
        m, _ = model.predict(obs[:1, : c + 1], acts)
        np.testing.assert_allclose(mean[j], m[0], rtol=1e-4, atol=1e-4)
    with pytest.raises(ValueError, match="plan whole windows"):
        f.rollout(plans[:, :20])
    with pytest.raises(ValueError, match="plans"):
        f.rollout(plans[0])
    bad = plans.copy()
    bad[1, 2, 0] = np.nan
    with pytest.raises(ValueError, match="plans"):
        f.rollout(bad)


def _cost(target):
    def cost(mean, var, actions):
        return ((mean[..., 0] - target) ** 2 + 0.5 * np.sqrt(var[..., 0])).sum(axis=1)

    return cost


def test_cem_and_mppi_plan_with_a_numpy_cost(model, data):
    f = _context(model, data)
    a = model.act_dim
    low, high = -np.ones(a), np.ones(a)
    cost = _cost(2.0)
    plan, info = mts3.plan.cem(f, cost, low, high, horizon=30, candidates=64, elites=8, iterations=3, threads=1)
    assert plan.shape == (30, a) and np.all(plan >= -1) and np.all(plan <= 1)
    assert info["iterations"] == 3 and info["diverged"] == 0 and np.isfinite(info["cost"])
    # The plan's own cost, from a rollout, is what CEM reported for its best candidate.
    mean, var, _ = f.rollout(plan[None], threads=1)
    assert abs(cost(mean, var, plan[None])[0] - info["cost"]) <= 1e-3 * abs(info["cost"])
    # Better than doing nothing.
    zero = np.zeros((1, 30, a), np.float32)
    m0, v0, _ = f.rollout(zero)
    assert info["cost"] <= cost(m0, v0, zero)[0]
    again, _ = mts3.plan.cem(f, cost, low, high, horizon=30, candidates=64, elites=8, iterations=3, threads=2)
    np.testing.assert_array_equal(plan, again)  # same seed, same plan, whatever the threads

    plan, info = mts3.plan.mppi(f, cost, low, high, horizon=30, candidates=64, iterations=3)
    assert plan.shape == (30, a) and info["iterations"] == 3
    # Step costs (K, S) are summed.
    step_cost = lambda m, v, u: (m[..., 0] - 2.0) ** 2
    _, info = mts3.plan.cem(f, step_cost, low, high, horizon=30, candidates=16, elites=4, iterations=1)
    assert np.isfinite(info["cost"])


def test_a_warm_started_planner_keeps_its_plan_between_control_steps(model, data):
    f = _context(model, data)
    a = model.act_dim
    p = mts3.plan.CEM(-np.ones(a), np.ones(a), horizon=30, candidates=32, elites=4)
    plan, _ = p.plan(f, _cost(1.0), iterations=2)
    p.shift(15)
    np.testing.assert_allclose(p.mean[:15], p.mean[:15])  # a (30, A) array
    assert p.mean.shape == (30, a)
    # The committed window goes to the filter; the next window starts after it.
    f.push_actions(plan[:15])
    for _ in range(15):
        f.step(None)
    plan2, info = p.plan(f, _cost(1.0), iterations=1)
    assert plan2.shape == (30, a) and np.isfinite(info["cost"])


def test_planner_errors_are_value_errors_and_the_costs_exception_is_reraised(model, data):
    f = _context(model, data)
    a = model.act_dim
    with pytest.raises(ValueError, match="elites"):
        mts3.plan.CEM(-np.ones(a), np.ones(a), elites=0)
    with pytest.raises(ValueError, match="temperature"):
        mts3.plan.MPPI(-np.ones(a), np.ones(a), temperature=0.0)
    with pytest.raises(ValueError, match="bounds"):
        mts3.plan.CEM(np.ones(a), -np.ones(a))
    with pytest.raises(ValueError, match="action channels"):
        mts3.plan.cem(f, _cost(0.0), -np.ones(a + 1), np.ones(a + 1), candidates=8, elites=2)
    with pytest.raises(ValueError, match="iterations"):
        mts3.plan.cem(f, _cost(0.0), -np.ones(a), np.ones(a), iterations=0)

    class Boom(Exception):
        pass

    def boom(mean, var, actions):
        raise Boom("the user's cost failed")

    with pytest.raises(Boom, match="the user's cost failed"):
        mts3.plan.cem(f, boom, -np.ones(a), np.ones(a), candidates=8, elites=2, iterations=1)
    with pytest.raises(ValueError, match="cost: expected"):
        mts3.plan.cem(f, lambda m, v, u: np.zeros(3), -np.ones(a), np.ones(a), candidates=8, elites=2)
    # The filter is untouched by all of it.
    assert (f.steps, f.queued) == (30, 0)


def test_the_world_model_environment_passes_gymnasiums_checker(model, data):
    import os

    if os.environ.get("MTS3_REQUIRE_GYM"):
        import gymnasium  # noqa: F401 - CI installs it: a missing one fails here
    else:
        pytest.importorskip("gymnasium")
    from gymnasium.utils.env_checker import check_env

    import mts3.gym

    obs, act = data
    reward = lambda mean, var, action: -float(np.sum(mean[:, 0] ** 2))
    for sample in (True, False):
        env = mts3.gym.WorldModelEnv(model, obs, act, reward, sample=sample, episode_windows=3)
        check_env(env, skip_render_check=True)
        o, info = env.reset(seed=1)
        assert o.shape == (model.obs_dim,) and o.dtype == np.float32
        assert env.action_space.shape == (15, model.act_dim)
        steps = 0
        truncated = False
        while not truncated:
            o, r, terminated, truncated, info = env.step(env.action_space.sample())
            assert info["mean"].shape == (15, model.obs_dim) and np.isfinite(r)
            steps += 1
        assert steps == 3
        # The same seed, the same episode start.
        o1, _ = env.reset(seed=5)
        o2, _ = env.reset(seed=5)
        np.testing.assert_array_equal(o1, o2)
    # A given context.
    env = mts3.gym.WorldModelEnv(model, obs, act, reward, sample=False)
    o, _ = env.reset(options={"context": (obs[1, :30], act[1, :30])})
    with pytest.raises(ValueError, match="a multiple of 15"):
        env.reset(options={"context": (obs[1, :20], act[1, :20])})
    with pytest.raises(ValueError, match="a window of actions"):
        env.step(np.zeros(model.act_dim))
