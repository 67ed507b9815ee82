"""Model-predictive planning on a trained MTS3 model: the cross-entropy method and MPPI.

Candidate plans are branched off a :class:`mts3.Filter`'s belief and rolled out in Rust with
the GIL released (:meth:`mts3.Filter.rollout`); the cost is yours, called once per iteration on
all candidates at once with NumPy arrays::

    def cost(mean, var, actions):          # (K, S, D), (K, S, D), (K, H, A)
        risk = mean[..., 0] + 2.0 * np.sqrt(var[..., 0])   # mean + β·σ, per step
        return risk.sum(axis=1)            # (K,) — or return (K, S) step costs

    plan, info = mts3.plan.cem(f, cost, low, high, horizon=30)

``plan`` is ``(H, A)``; commit its first window (``f.push_actions(plan[:f.window])``), step the
filter through it with the real observations, and plan again at the next window's start. To
warm-start from the shifted previous plan, keep a planner: ``p = mts3.plan.CEM(low, high)``,
``p.plan(f, cost)``, ``p.shift(f.window)``. A plan must end at a window boundary: at the
window's start with nothing queued, a horizon that is a multiple of ``f.window``.

The current observation — the one at the window's start, which the filter cannot step before
the window's actions are chosen — is given as ``observed=``: the rollout's first step takes it.
"""

from typing import Any, Callable, Dict, Optional, Tuple

import numpy as np

from ._mts3 import CEM, MPPI, Filter

Cost = Callable[[np.ndarray, np.ndarray, np.ndarray], Any]

__all__ = ["CEM", "MPPI", "cem", "mppi"]


def cem(
    filter: Filter,
    cost: Cost,
    low: Any,
    high: Any,
    *,
    horizon: int = 30,
    candidates: int = 500,
    elites: int = 50,
    iterations: int = 10,
    time_budget: Optional[float] = None,
    init_std: float = 0.5,
    alpha: float = 0.1,
    seed: int = 0,
    observed: Any = None,
    threads: Optional[int] = None,
) -> Tuple[np.ndarray, Dict[str, Any]]:
    """One control step of the cross-entropy method on ``filter``'s belief: the best of
    ``candidates`` plans per iteration over ``iterations`` (or ``time_budget`` seconds), its
    Gaussian refitted to the ``elites`` lowest costs. Returns ``(plan, info)``: ``(horizon, A)``
    and ``{"cost", "iterations", "diverged"}``."""
    p = CEM(
        low,
        high,
        horizon=horizon,
        candidates=candidates,
        elites=elites,
        init_std=init_std,
        alpha=alpha,
        seed=seed,
    )
    return p.plan(
        filter,
        cost,
        observed=observed,
        iterations=iterations,
        time_budget=time_budget,
        threads=threads,
    )


def mppi(
    filter: Filter,
    cost: Cost,
    low: Any,
    high: Any,
    *,
    horizon: int = 30,
    candidates: int = 500,
    iterations: int = 10,
    time_budget: Optional[float] = None,
    noise_std: float = 0.3,
    temperature: float = 1.0,
    seed: int = 0,
    observed: Any = None,
    threads: Optional[int] = None,
) -> Tuple[np.ndarray, Dict[str, Any]]:
    """One control step of MPPI on ``filter``'s belief: the nominal plan moved to the
    candidates' mean weighted by ``exp(−(S − min S)/temperature)``, ``iterations`` times (or for
    ``time_budget`` seconds). Returns ``(plan, info)`` as :func:`cem`."""
    p = MPPI(
        low,
        high,
        horizon=horizon,
        candidates=candidates,
        noise_std=noise_std,
        temperature=temperature,
        seed=seed,
    )
    return p.plan(
        filter,
        cost,
        observed=observed,
        iterations=iterations,
        time_budget=time_budget,
        threads=threads,
    )
