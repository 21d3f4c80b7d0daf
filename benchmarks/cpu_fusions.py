"""The CPU compiler's YNN fusions on and off: step time of the solver's chunk (xla_options).

    python benchmarks/cpu_fusions.py [--cases hydrostatic:0.01:float64 ...] [--steps 10]
        [--repeats 3] [--json benchmarks/results/cpu_fusions.json]

For each case:d:dtype, one chunk is compiled twice, with XLA's default options (YNN
fusions on, as jaxlib 0.10 does) and with ``xla_options.NO_YNN``, and timed alternately
(``ab_chunk``). Recorded per case: the step time each way, their ratio, the YNN fusions
in each compiled chunk, and the largest differences between the two of the end
pressure and positions: the option changes the summation order, not the sums.
"""

from __future__ import annotations

from ab_chunk import main

from porisph_jax import xla_options

DEFAULT = ["hydrostatic:0.01:float64", "hydrostatic:0.01:float32", "dam_break:0.02:float32"]
VARIANTS = {"default": (None, None), "no_ynn": (xla_options.NO_YNN, None)}


def count_fusions(row):
    for name, compiled in row["compiled"].items():
        row[f"ynn_fusions_{name}"] = compiled.as_text().count("__ynn_fusion")


if __name__ == "__main__":
    main(VARIANTS, DEFAULT, "benchmarks/results/cpu_fusions.json", extra=count_fusions)
