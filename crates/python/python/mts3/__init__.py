"""MTS3, the multi time scale state space world model (Shaj et al., NeurIPS 2023), in Rust.

NumPy in, NumPy out; shapes are ``(batch, time, channels)``, float32 or float64 (float32
C-contiguous arrays are read in place). The same checked config, training path, checkpoint,
prediction protocol and streaming filter as the ``mts3`` program::

    import mts3
    obs, act = mts3.simulate("switching-lds", trajectories=20, steps=200, seed=0)
    cfg = mts3.Config(latent=4, strides=[15], seq_len=60, epochs=3)
    model = mts3.train(cfg, obs, act)                 # a run folder: model.run_dir
    mean, var = model.predict(obs[:2, :30], act[:2, :60])   # o_30 … o_60
    f = model.filter()
    f.push_actions(act[0, :15])
    mean, var = f.step(obs[0, 0])                     # o_0 in, prediction of o_1 out

Errors are ``ValueError`` (bad input or config) and ``OSError`` (files) with the one-line
message the ``mts3`` program prints. Progress goes to the ``callback`` of :func:`train`, or else
to the ``logging`` logger ``"mts3"``.
"""

from ._mts3 import (
    SIMULATORS,
    Config,
    Filter,
    Model,
    __version__,
    resume,
    simulate,
    train,
)

__all__ = [
    "SIMULATORS",
    "Config",
    "Filter",
    "Model",
    "__version__",
    "resume",
    "simulate",
    "train",
]
