"""Type stubs of the `mts3` package (the native module `mts3._mts3`)."""

import os
from typing import Any, Callable, Dict, List, Optional, Tuple, Union

import numpy as np
import numpy.typing as npt

__version__: str
SIMULATORS: Tuple[str, ...]

ArrayLike = npt.ArrayLike
F32 = npt.NDArray[np.float32]
PathLike = Union[str, os.PathLike[str]]

class Config:
    """A run configuration: the `mts3 train` TOML format, checked the same way.

    Keyword arguments are config keys; a key names its section where only one section has it
    (``Config(latent=4, strides=[15], epochs=3)``), and a section can be given whole as a dict
    (``Config(train={"seed": 1}, data={"seed": 2})``). Unknown keys are refused by name.
    ``[data]`` needs no source: :func:`train` gives the data as arrays (its ``seq_len``,
    ``window_stride``, ``validation``, ``test``, ``split_seed`` and ``rate_hz`` apply to them).
    """

    def __init__(self, **kwargs: Any) -> None: ...
    @staticmethod
    def load(path: PathLike) -> Config:
        """Reads a TOML run config (relative paths are relative to its folder)."""
    @staticmethod
    def from_toml(text: str) -> Config:
        """Parses TOML text."""
    def to_toml(self) -> str:
        """The config as TOML, every key written."""
    def to_dict(self) -> Dict[str, Any]:
        """The config as a dict of sections."""
    def replace(self, **kwargs: Any) -> Config:
        """A copy with some keys changed (keyword arguments as for ``Config(...)``)."""

class Filter:
    """The model online, one step at a time (no allocation per step in the core).

    Queue planned actions with :meth:`push_actions`; a window's first step needs that whole
    window's actions queued. Then call :meth:`step` once per control step.
    """

    def push_actions(self, actions: ArrayLike) -> None:
        """Queues planned actions, ``(n, A)`` or ``(A,)``, applied at the next steps."""
    def step(self, obs: Optional[ArrayLike] = None) -> Tuple[F32, F32]:
        """Advances one step with ``obs`` ``(D,)`` (``None``: missing) and the next queued
        action; returns ``(mean, var)`` ``(D,)`` of the next observation."""
    def reset(self) -> None:
        """Starts a new sequence: initial beliefs, empty queue."""
    @property
    def queued(self) -> int:
        """Actions queued and not yet applied."""
    @property
    def steps(self) -> int:
        """Steps taken since the start or the last :meth:`reset`."""
    @property
    def window(self) -> int:
        """The top window ``H`` (1 for a one-level model): a plan ends at a multiple of it."""
    def rollout(
        self,
        plans: ArrayLike,
        *,
        observed: Optional[ArrayLike] = None,
        threads: Optional[int] = None,
    ) -> Tuple[F32, F32, "np.ndarray"]:
        """Rolls out candidate plans ``(K, H, A)`` from the filter's belief (the queued actions,
        then each candidate's; the first step with the current observation ``observed``
        ``(D,)`` where given), the GIL released; the filter is unchanged. Returns ``(mean, var,
        diverged)``: ``(K, S, D)`` each for the ``S`` predicted steps, and per candidate the
        first step that diverged (``-1``: none). A plan must end at a window boundary."""

class Model:
    """A trained model (MTS3 or a baseline) in the data's units."""

    @staticmethod
    def load(path: PathLike) -> Model:
        """Loads a checkpoint of ``Model.save``, :func:`train` or ``mts3 train`` (a run folder
        stands for its ``checkpoint.safetensors``)."""
    def save(self, path: PathLike) -> None:
        """Writes the checkpoint (safetensors, the CLI's format) atomically."""
    @property
    def obs_dim(self) -> int: ...
    @property
    def act_dim(self) -> int: ...
    @property
    def kind(self) -> str: ...
    @property
    def parameters(self) -> int: ...
    @property
    def window(self) -> int:
        """The top window ``H``: a prediction's actions cover a multiple of it."""
    @property
    def seq_len(self) -> int: ...
    @property
    def rate_hz(self) -> float: ...
    @property
    def channels(self) -> List[str]: ...
    @property
    def action_channels(self) -> List[str]: ...
    @property
    def run_dir(self) -> Optional[str]:
        """The run folder of a model returned by :func:`train`."""
    @property
    def report(self) -> Optional[str]:
        """The run's tables (its ``eval.md``) for a model returned by :func:`train`."""
    def context_steps(self, steps: int) -> int:
        """Observed steps of the protocol for sequences of ``steps`` steps, as in training."""
    def predict(self, context_obs: ArrayLike, actions: ArrayLike) -> Tuple[F32, F32]:
        """Predicts after an observed context under planned actions (GIL released).

        ``context_obs``: ``(batch, C, D)`` observations ``o_0 … o_{C−1}``; ``actions``:
        ``(batch, T, A)`` actions ``a_0 … a_{T−1}`` covering the context and the horizon
        (``T = C + horizon``, a multiple of :attr:`window`; ``a_t`` acts after ``o_t``).
        Returns ``(mean, var)`` of shape ``(batch, T − C + 1, D)``: row ``k`` predicts
        ``o_{C+k}``, as ``mts3 predict`` writes them. 2-D inputs are one sequence. A value more
        than 1e6 training standard deviations from its channel's mean is refused (``ValueError``),
        as ``mts3 predict`` refuses it; so are the filter's.
        """
    def evaluate(
        self,
        obs: ArrayLike,
        act: ArrayLike,
        *,
        context_steps: Optional[int] = None,
        bin_width: int = 50,
    ) -> Dict[str, Any]:
        """Scores the long-horizon protocol on ``obs`` ``(N, T + 1, D)`` under ``act``
        ``(N, T, A)``: the first ``context_steps`` observed (default: as in training), the
        rest predicted. Returns the scores (RMSE, NLL, CRPS, coverage per horizon bin, and
        hold-last's) as a dict; ``"table"`` holds them as the tables of ``mts3 eval``.

        A forecast that leaves the plausible range is scored on the steps before it did:
        ``"diverged"`` says where and in how many sequences (``None`` when it held), the
        table marks the bins after it ✗, and the ``mts3`` logger warns once."""
    def filter(self) -> Filter:
        """A streaming filter of this MTS3 model."""

def simulate(name: str, trajectories: int, steps: int, seed: int = 0) -> Tuple[F32, F32]:
    """Trajectories of a built-in simulator (:data:`SIMULATORS`): ``(obs, act)`` of shapes
    ``(trajectories, steps + 1, D)`` (states ``o_0 … o_steps``) and ``(trajectories, steps, A)``."""

def train(
    config: Config,
    obs: Optional[ArrayLike] = None,
    act: Optional[ArrayLike] = None,
    *,
    val: Optional[Tuple[ArrayLike, ArrayLike]] = None,
    out_dir: Optional[PathLike] = None,
    replace: bool = False,
    epochs: Optional[int] = None,
    time_budget_s: Optional[float] = None,
    callback: Optional[Callable[[Dict[str, Any]], Any]] = None,
) -> Model:
    """Trains on trajectories ``obs`` ``(N, L, D)`` under ``act`` ``(N, L − 1, A)`` (or
    ``(N, L, A)``, the last action unused), cut and split as ``mts3 train`` cuts a CSV folder's
    (``[data] seq_len``, default the whole trajectories; ``validation`` and ``test`` drawn by
    their sizes, or ``val=(obs, act)`` for validation). Without ``obs`` and ``act``, trains on
    the data the config's ``[data]`` names (a simulator or a path), as ``mts3 train --config``
    does: ``mts3.train(mts3.Config.load("plan/…/config.toml"), out_dir=…)`` is one run of a
    reproduce plan. Writes a run folder (``out_dir``,
    ``[run] out``, or a new temporary folder: ``Model.run_dir``). ``epochs`` and
    ``time_budget_s`` override ``[train]`` as ``--epochs`` and ``--minutes`` do. ``callback``
    receives a dict per epoch (``epoch``, ``epochs_done``, ``epoch_limit``, ``train_nll``,
    ``val_nll``, ``val_coverage_90``, ``elapsed_s``, ``grad_norm_mean``, ``grad_norm_max``,
    ``clipped`` (the gradient norm before the clip over the epoch's steps, and the share of steps
    clipped), ``lr`` (the epoch's learning rate), ``budget_left_s``, ``is_best``, ``is_last``, ``line``); without one, epochs go to the ``logging`` logger ``"mts3"``.
    Ctrl-C stops after the current epoch with ``KeyboardInterrupt``, leaving a run that
    :func:`resume` continues (after the last epoch, the finished run is kept and the
    ``KeyboardInterrupt`` still raised; so is an exception of ``callback``). The GIL is released
    while training."""

def resume(
    run_dir: PathLike,
    obs: ArrayLike,
    act: ArrayLike,
    *,
    val: Optional[Tuple[ArrayLike, ArrayLike]] = None,
    callback: Optional[Callable[[Dict[str, Any]], Any]] = None,
) -> Model:
    """Continues the stopped run in ``run_dir`` on the same arrays (others are refused)."""
