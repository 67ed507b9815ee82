"""The eigenvalue moduli of a trained MTS3's transitions, from its run folder's checkpoint.

For each run: the fast transition `fast.A` and every slow level's `levelK.X` (each `2m × 2m`,
docs/math.md §3–§4), their spectral radius ρ, how many modes lie above 1 (they grow over an
open loop) and above `--above` (they remember), and the median modulus. With
`stable_transitions` every ρ is at most 0.9999; with the default projection (`"rescale"`,
docs/math.md (M42)) a slow level whose modes the data pushes past the bound keeps few modes,
with `stable_projection = "clip_eigenvalues"` (M42b) it keeps the others (docs/RESULTS.md,
"The transition bound"). Needs numpy and safetensors.

    python examples/python/transition_spectra.py runs/mts3-seed0 runs/mts3-paper-seed0 [--above 0.5]
"""
import argparse
import os
import sys

import numpy as np
from safetensors.numpy import load_file


def transitions(run):
    """`{name: matrix}` of the run's transitions, fast first, in f64."""
    path = os.path.join(run, "checkpoint.safetensors")
    tensors = load_file(path)
    names = sorted(
        (n for n in tensors if n == "fast.A" or (n.startswith("level") and n.endswith(".X"))),
        key=lambda n: (n != "fast.A", n),
    )
    if not names:
        raise ValueError(f"{path}: no fast.A or levelK.X: not an MTS3 checkpoint")
    return {n: tensors[n].astype(np.float64) for n in names}


def spectrum(matrix, above):
    moduli = np.sort(np.abs(np.linalg.eigvals(matrix)))[::-1]
    return {
        "rho": float(moduli[0]),
        "above_one": int((moduli > 1.0).sum()),
        "above": int((moduli > above).sum()),
        "median": float(np.median(moduli)),
        "modes": len(moduli),
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", help="run folders written by `mts3 train`")
    p.add_argument("--above", type=float, default=0.5, help="count the modes above this modulus")
    a = p.parse_args(argv)
    print(f"| run | transition | ρ | modes above 1 | modes above {a.above} | median modulus |")
    print("|---|---|---:|---:|---:|---:|")
    for run in a.runs:
        try:
            mats = transitions(run)
        except (OSError, ValueError) as e:
            print(f"transition_spectra: {e}", file=sys.stderr)
            return 1
        for name, m in mats.items():
            s = spectrum(m, a.above)
            print(
                f"| {run} | {name} | {s['rho']:.4f} | {s['above_one']} | "
                f"{s['above']} of {s['modes']} | {s['median']:.3f} |"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
