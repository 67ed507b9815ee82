"""A `gymnasium <https://gymnasium.farama.org>`_ environment whose dynamics are a trained MTS3
model (``pip install mts3[gym]``): a learned simulator to train or test a policy in.

One environment step is one window of the model's top level (``model.filter().window`` steps):
the slow scale summarises each window's actions, so the model needs a window's plan before it
predicts the window. The action is ``(H, A)``, the observation ``(D,)`` — the last predicted
observation of the window — and ``info`` holds every step's predicted ``mean`` and ``var``
``(H, D)``.

``reset`` runs the filter over a context: drawn from the ``obs``, ``act`` arrays given (a
sequence, and its first ``context_windows`` windows), or given as
``options={"context": (obs, act)}`` (``(C, D)``, ``(C, A)``, ``C`` a multiple of ``H``). With
``sample=True`` (the default) each next observation is drawn from the predicted Gaussian and
fed back to the filter as observed, as a simulator would produce it; with ``sample=False`` the
environment returns the predicted mean and the filter runs open loop.

The reward is yours: ``reward(mean, var, action) -> float`` on the window's ``(H, D)``
predictions and its ``(H, A)`` actions.
"""

from typing import Any, Callable, Dict, Optional, Tuple

import numpy as np

try:
    import gymnasium
    from gymnasium import spaces
except ImportError as e:  # pragma: no cover - the message is the point
    raise ImportError(
        "mts3.gym needs gymnasium: pip install 'mts3[gym]' (or gymnasium>=1.0)"
    ) from e

from ._mts3 import Model

Reward = Callable[[np.ndarray, np.ndarray, np.ndarray], float]

__all__ = ["WorldModelEnv"]


class WorldModelEnv(gymnasium.Env):
    """The learned model as a gymnasium environment (see the module's doc)."""

    metadata: Dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        model: Model,
        obs: np.ndarray,
        act: np.ndarray,
        reward: Reward,
        *,
        context_windows: int = 2,
        episode_windows: int = 10,
        sample: bool = True,
        action_low: Any = None,
        action_high: Any = None,
    ) -> None:
        f = model.filter()
        self._model = model
        self._window = h = f.window
        d, a = model.obs_dim, model.act_dim
        obs = np.asarray(obs, dtype=np.float32)
        act = np.asarray(act, dtype=np.float32)
        if obs.ndim != 3 or obs.shape[2] != d or act.ndim != 3 or act.shape[2] != a:
            raise ValueError(
                f"obs, act: expected (N, T, {d}) and (N, T, {a}), got {obs.shape} and {act.shape}"
            )
        if context_windows < 1 or episode_windows < 1:
            raise ValueError("context_windows and episode_windows must be at least 1")
        c = context_windows * h
        if min(obs.shape[1], act.shape[1]) < c:
            raise ValueError(
                f"obs, act: {obs.shape[1]} steps cannot hold a context of {context_windows} "
                f"windows of {h}"
            )
        if not callable(reward):
            raise ValueError("reward: expected a function reward(mean, var, action) -> float")
        self._obs, self._act, self._context = obs, act, c
        self._reward, self._episode = reward, episode_windows
        self._sample = sample
        low = act.min(axis=(0, 1)) if action_low is None else np.asarray(action_low, np.float32)
        high = act.max(axis=(0, 1)) if action_high is None else np.asarray(action_high, np.float32)
        self.action_space = spaces.Box(
            low=np.broadcast_to(low, (h, a)).astype(np.float32),
            high=np.broadcast_to(high, (h, a)).astype(np.float32),
            dtype=np.float32,
        )
        # What the program calls plausible: within 1e6 training standard deviations of the
        # data's mean (the model refuses observations beyond it).
        mu, sd = obs.mean(axis=(0, 1)), obs.std(axis=(0, 1)) + 1e-6
        self.observation_space = spaces.Box(
            (mu - 1e6 * sd).astype(np.float32), (mu + 1e6 * sd).astype(np.float32), dtype=np.float32
        )
        self._filter = f
        self._next: Optional[np.ndarray] = None
        self._windows = 0

    def _draw(self, mean: np.ndarray, var: np.ndarray) -> np.ndarray:
        if not self._sample:
            return mean.astype(np.float32)
        z = self.np_random.standard_normal(mean.shape)
        return (mean + np.sqrt(var) * z).astype(np.float32)

    def reset(
        self, *, seed: Optional[int] = None, options: Optional[Dict[str, Any]] = None
    ) -> Tuple[np.ndarray, Dict[str, Any]]:
        super().reset(seed=seed)
        if options and "context" in options:
            obs, act = (np.asarray(x, dtype=np.float32) for x in options["context"])
            h = self._window
            if obs.ndim != 2 or act.shape != (obs.shape[0], self._model.act_dim) or obs.shape[0] % h:
                raise ValueError(
                    f"options['context']: expected (C, {self._model.obs_dim}) and "
                    f"(C, {self._model.act_dim}) with C a multiple of {h}, got {obs.shape} "
                    f"and {act.shape}"
                )
        else:
            n = int(self.np_random.integers(self._obs.shape[0]))
            obs, act = self._obs[n, : self._context], self._act[n, : self._context]
        f = self._filter
        f.reset()
        f.push_actions(act)
        mean = var = None
        for o in obs:
            mean, var = f.step(o)
        self._next = self._draw(mean, var)
        self._windows = 0
        return self._next, {"mean": mean, "var": var}

    def step(self, action: Any) -> Tuple[np.ndarray, float, bool, bool, Dict[str, Any]]:
        if self._next is None:
            raise RuntimeError("step before reset: call reset() first")
        action = np.asarray(action, dtype=np.float32)
        if action.shape != self.action_space.shape:
            raise ValueError(
                f"action: expected shape {self.action_space.shape} (a window of actions), got "
                f"{action.shape}"
            )
        f = self._filter
        f.push_actions(np.clip(action, self.action_space.low, self.action_space.high))
        means, variances = [], []
        for _ in range(self._window):
            # The next observation, drawn and fed back as observed, or open loop on the mean.
            mean, var = f.step(self._next if self._sample else None)
            means.append(mean)
            variances.append(var)
            self._next = self._draw(mean, var)
        means_a, vars_a = np.stack(means), np.stack(variances)
        reward = float(self._reward(means_a, vars_a, action))
        self._windows += 1
        truncated = self._windows >= self._episode
        return self._next, reward, False, truncated, {"mean": means_a, "var": vars_a}
