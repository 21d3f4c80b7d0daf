"""Observation file for calibrating alpha, beta of the Liu et al. (1999) crushed rock.

    python examples/calibration/liu1999_obs.py [--times 0.4,0.8,1.2,1.6] > liu1999_obs.toml
    porisph calibrate porisph_jax/cases/liu1999.toml liu1999_obs.toml --dx 0.01

Reads the measured free-surface profiles eta(x) (``t_<time>s.dat``: x [m], eta [m] above
the floor) from the reference folder (``cases.reference_root()``) and writes them as
``[[profile]]`` tables (the ``level`` probe: the depth of the wet column, pores counted
full, which is the free-surface elevation above the floor wherever the water reaches the
floor, as in this dam break), fitting the factors on the Du Plessis alpha and beta of
material 0. Each profile has the weight 1 and the residual scale 10 mm (the case's
acceptance RMS).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from porisph_jax import cases  # noqa: E402


def observation_text(folder: Path, times: list[float], sigma: float = 0.01) -> str:
    lines = [
        'parameters = ["porous[0].alpha_factor", "porous[0].beta_factor"]',
        "every = 20",
        "[bounds]",
        '"porous[0].alpha_factor" = [0.05, 20.0]',
        '"porous[0].beta_factor" = [0.05, 20.0]',
    ]
    for t in times:
        data = np.loadtxt(folder / f"t_{t:.1f}s.dat")
        lines += ["", "[[profile]]", f"time = {t!r}", f"sigma = {sigma!r}"]
        lines.append("x = [" + ", ".join(f"{v:.6g}" for v in data[:, 0]) + "]")
        lines.append("level = [" + ", ".join(f"{v:.6g}" for v in data[:, 1]) + "]")
    return "\n".join(lines) + "\n"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--times", default="0.4,0.8,1.2,1.6")
    args = ap.parse_args()
    folder = cases.reference_root() / "liu1999_porous_dam_break"
    times = [float(t) for t in args.times.split(",")]
    print(observation_text(folder, times), end="")


if __name__ == "__main__":
    main()
