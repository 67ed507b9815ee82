"""Train MTS3 on simulated arrays, predict a long horizon, run the filter online, and plot.

    pip install ./crates/python      # once, from the checkout (matplotlib optional)
    python examples/python/quickstart.py
"""

import sys

import numpy as np

import mts3

# Forty trajectories of a switching linear system: 301 states and 300 actions each.
obs, act = mts3.simulate("switching-lds", trajectories=40, steps=300, seed=0)

cfg = mts3.Config(latent=16, strides=[15], seq_len=60, window_stride=15, lr=1e-2, test=0)
model = mts3.train(cfg, obs, act, epochs=15, callback=lambda e: print(e["line"]))
print(model, "in", model.run_dir)

# Fresh trajectories: observe two windows (30 steps), predict the next 30 under the planned actions.
test_obs, test_act = mts3.simulate("switching-lds", trajectories=4, steps=60, seed=1)
mean, var = model.predict(test_obs[:, :30], test_act)  # rows predict o_30 … o_60
scores = model.evaluate(test_obs, test_act, context_steps=30)
print(scores["table"])

# The same predictions online, as a control loop gets them.
f = model.filter()
pushed = 0
for t in range(60):
    while pushed < min(60, t + model.window):  # a window's plan before its first step
        f.push_actions(test_act[0, pushed])
        pushed += 1
    m, v = f.step(test_obs[0, t] if t < 30 else None)
    if t == 59:
        print("o_60 online ", m, "batch", mean[0, -1])

try:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
except ImportError:
    print("matplotlib is not installed: no plot", file=sys.stderr)
    sys.exit(0)

steps = np.arange(61)
fig, axes = plt.subplots(model.obs_dim, 1, sharex=True, figsize=(7, 5))
for d, ax in enumerate(np.atleast_1d(axes)):
    std = np.sqrt(var[0, :, d])
    ax.plot(steps, test_obs[0, :, d], "k", lw=1, label="observed")
    ax.plot(steps[30:], mean[0, :, d], "C0", label="MTS3 mean")
    ax.fill_between(steps[30:], mean[0, :, d] - 2 * std, mean[0, :, d] + 2 * std, alpha=0.3, label="± 2σ")
    ax.axvline(30, color="grey", ls=":")
    ax.set_ylabel(model.channels[d])
np.atleast_1d(axes)[0].legend(loc="upper left")
np.atleast_1d(axes)[-1].set_xlabel("step")
fig.tight_layout()
fig.savefig("quickstart.png", dpi=120)
print("wrote quickstart.png")
