"""Golden figures that hold on any CPU: the figures, how each is pinned, how to re-pin.

A figure that went through an integrator differs between machines in its last digits:
numpy's SIMD dispatch (AVX-512 / AVX2 / SSE), glibc's libm variants (FMA or not) and the
code numba generates change the rounding of the same sums. What that does to a figure
depends on the run (docs/testing.md, "Figures across machines", has the measured spread):

* a run that settles (``Smooth``) damps a rounding difference: its RMS is pinned to
  ``SMOOTH_REL`` relative, far above the spread measured between CPU paths (1.6e-11) and
  far below the smallest real difference between two pinned figures (3e-6); one through
  the real sensor's quantisation (the default axis's [sensors]: the DBC's LSBs) to
  ``SENSED_REL``: a sample at a rounding edge flips by one LSB when the CPU path rounds
  the position differently, and the RMS moves by that (1.5e-4 measured);
* a run that limit-cycles or chatters (``LimitCycle``: the paper's gains with latency, the
  static-valve design on the real valve) amplifies it: its RMS is a statistic of the orbit
  (2.9 % apart between CPU paths), so it is checked by what defines the limit cycle: the
  sample-to-sample swing of u in volts, the saturated fraction and an RMS band.

``python tests/golden.py`` recomputes every figure on this machine and prints ``FIGURES``
in this file's own structure (the right kind chosen by the run's ``du_rms_after_1s``), so a
change that moves the figures on purpose re-pins them by pasting that table over this one.
``tools/golden-spread`` runs the figure tests with the CPU paths reduced (the CI step).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass

#: relative tolerance of a smooth run's RMS (spread measured between CPU paths: 1.6e-11)
SMOOTH_REL = 1e-7
#: ... of a smooth run through the quantising sensor (spread measured: 1.5e-4, case 1 on
#: the default axis; the smallest real difference between two such figures: 2 %)
SENSED_REL = 2e-3
#: a smooth run's sample-to-sample change of u after 1 s stays below this [V]
SMOOTH_DU_MAX = 0.1
#: a limit cycle swings u by at least this per sample after 1 s [V]
LIMIT_CYCLE_DU_MIN = 1.0
#: a limit cycle's RMS of e1, du_rms and saturated fraction: relative band / absolute band
#: (measured spread between CPU paths: 2.9 % / 1.1 % / 0.003)
LIMIT_CYCLE_RMS_REL = 0.15
LIMIT_CYCLE_DU_REL = 0.10
LIMIT_CYCLE_SAT_ABS = 0.02


@dataclass(frozen=True)
class Smooth:
    """A run that settles: RMS of e1 [m] as recomputed on the machine it was pinned on."""

    rms: float
    rel: float = SMOOTH_REL  #: SENSED_REL for a run through the quantising sensor

    def check(self, metrics: dict[str, float], name: str = "") -> None:
        """Assert that ``metrics`` (a sim's ``.metrics``) is this smooth run."""
        assert metrics["finite"], name
        assert metrics["du_rms_after_1s"] < SMOOTH_DU_MAX, (name, metrics["du_rms_after_1s"])
        assert metrics["saturated_fraction"] == 0.0, (name, metrics["saturated_fraction"])
        assert close(metrics["rms"], self.rms, self.rel), (name, metrics["rms"], self.rms)


@dataclass(frozen=True)
class LimitCycle:
    """A run that limit-cycles: its RMS of e1 [m], RMS of u[k] - u[k-1] after 1 s [V] and
    share of samples at +-u_max, as measured on the machine it was pinned on."""

    rms: float
    du_rms_after_1s: float
    saturated_fraction: float

    def check(self, metrics: dict[str, float], name: str = "") -> None:
        """Assert that ``metrics`` is this limit cycle, within the bands that hold across CPUs."""
        assert metrics["finite"], name
        du, sat, rms = (metrics[k] for k in ("du_rms_after_1s", "saturated_fraction", "rms"))
        assert du >= LIMIT_CYCLE_DU_MIN, (name, "no longer a limit cycle", du)
        assert abs(du / self.du_rms_after_1s - 1.0) <= LIMIT_CYCLE_DU_REL, (name, du)
        assert abs(sat - self.saturated_fraction) <= LIMIT_CYCLE_SAT_ABS, (name, sat)
        assert abs(rms / self.rms - 1.0) <= LIMIT_CYCLE_RMS_REL, (name, rms, self.rms)


Figure = Smooth | LimitCycle


def close(value: float, pinned: float, rel: float = SMOOTH_REL) -> bool:
    """A smooth run's figure ``value`` equals ``pinned`` up to the CPU paths' rounding."""
    return math.isclose(value, pinned, rel_tol=rel, abs_tol=0.0)


#: name -> the run's figure, as `ehs-rt sim` / `ehs-rt reproduce` print them (20 s / 10 s);
#: `recompute(name)` says which run each name is
FIGURES: dict[str, Figure] = {
    'ideal case1 cfvftc-adc shipped': Smooth(3.1868902478402916e-06),
    'ideal case1 cfvftc-adc paper': Smooth(1.0157020459679276e-05),
    'ideal case1 cfvftc-dc shipped': Smooth(3.085569757880683e-05),
    'ideal case1 cfvftc-dc paper': Smooth(3.0271209110637584e-05),
    'ideal case1 cftc shipped': Smooth(4.652349498458594e-05),
    'ideal case1 cftc paper': Smooth(3.581484759847083e-05),
    'ideal case1 pid shipped': Smooth(0.00036311260865319253),
    'ideal case1 latency 0.0 shipped': Smooth(3.1868902478402916e-06),
    'ideal case1 latency 0.0 paper': Smooth(1.0157020459679276e-05),
    'ideal case1 latency 0.2 shipped': Smooth(3.1868997569854224e-06),
    'ideal case1 latency 0.2 paper': LimitCycle(1.362278100117907e-05, 5.883, 0.331),
    'ideal case1 latency 0.4 shipped': Smooth(3.186916737927885e-06),
    'ideal case1 latency 0.4 paper': LimitCycle(0.0006319592210631098, 4.577, 0.947),
    'ideal case1 latency 0.6 shipped': Smooth(3.1869725606944634e-06),
    'ideal case1 latency 0.6 paper': LimitCycle(0.0014023395149419607, 4.210, 0.977),
    'ideal case1 latency 0.7 shipped': Smooth(3.187485607488535e-06),
    'ideal case1 latency 0.7 paper': LimitCycle(0.0015978344045806804, 4.166, 0.981),
    'valve case1 latency 0.0': Smooth(3.7930641774304085e-06, SENSED_REL),
    'valve case1 latency 0.2': Smooth(3.871533419009373e-06, SENSED_REL),
    'valve case1 latency 0.4': Smooth(3.9787766221078985e-06, SENSED_REL),
    'valve case1 latency 0.6': Smooth(4.209241892975474e-06, SENSED_REL),
    'valve case1 latency 0.8': Smooth(5.1509540679532795e-06, SENSED_REL),
    'valve case1 latency 1.0': Smooth(6.057575829407379e-06, SENSED_REL),
    'valve case1 static design': LimitCycle(0.027571015489309365, 2.122, 0.998),
    'ideal case2 cfvftc-adc shipped': Smooth(6.664777698017599e-06),
    'ideal case2 cfvftc-adc paper': Smooth(1.5916947392156067e-05),
    'ideal case2 cfvftc-dc shipped': Smooth(3.282111325510507e-05),
    'ideal case2 cfvftc-dc paper': Smooth(3.16308531005262e-05),
    'ideal case2 cftc shipped': Smooth(4.548108775760537e-05),
    'ideal case2 cftc paper': Smooth(3.513885202872086e-05),
    'ideal case2 pid shipped': Smooth(0.0005486856589170775),
    'ideal case2 latency 0.0 shipped': Smooth(6.664777698017599e-06),
    'ideal case2 latency 0.0 paper': Smooth(1.5916947392156067e-05),
    'ideal case2 latency 0.2 shipped': Smooth(6.664806617403348e-06),
    'ideal case2 latency 0.2 paper': LimitCycle(1.808472837133472e-05, 5.839, 0.298),
    'ideal case2 latency 0.4 shipped': Smooth(6.6648576232915585e-06),
    'ideal case2 latency 0.4 paper': LimitCycle(0.0006023884521650266, 4.625, 0.924),
    'ideal case2 latency 0.6 shipped': Smooth(6.665003662784221e-06),
    'ideal case2 latency 0.6 paper': LimitCycle(0.001671553335088501, 4.110, 0.978),
    'ideal case2 latency 0.7 shipped': Smooth(6.665332853185335e-06),
    'ideal case2 latency 0.7 paper': LimitCycle(0.0019519931464302722, 4.061, 0.981),
    'valve case2 latency 0.0': Smooth(4.115271260692732e-06, SENSED_REL),
    'valve case2 latency 0.2': Smooth(4.208526457870884e-06, SENSED_REL),
    'valve case2 latency 0.4': Smooth(4.348248567242217e-06, SENSED_REL),
    'valve case2 latency 0.6': Smooth(4.81094734700462e-06, SENSED_REL),
    'valve case2 latency 0.8': Smooth(6.3979914995239985e-06, SENSED_REL),
    'valve case2 latency 1.0': Smooth(7.849272758902911e-06, SENSED_REL),
    'valve case2 static design': LimitCycle(0.021040352609587462, 2.187, 0.997),
}


def recompute(name: str) -> dict[str, float]:
    """The metrics of the run behind one figure (the name says which)."""
    from ehs_rt.axis.config import axis_config
    from ehs_rt.control import paper_gains
    from ehs_rt.sim import simulate
    from ehs_rt.sim.reproduce import paper_axis

    words = name.split()
    case = int(words[1][-1])
    if words[0] == "ideal":  # the paper's static valve: reproduce's setup
        gains = paper_gains() if words[-1] == "paper" else None
        if words[2] == "latency":
            return simulate("cfvftc-adc", case=case, latency=float(words[3]) * 1e-3,
                            config=paper_axis(), gains=gains).metrics
        return simulate(words[2], case=case, config=paper_axis(), gains=gains).metrics
    if words[2] == "latency":  # the default axis: the 150 Hz spool and the shipped design
        return simulate("cfvftc-adc", case=case, latency=float(words[3]) * 1e-3).metrics
    cfg = axis_config({"model": {"spool_model": "ideal"}})  # the static-valve design on it
    return simulate("cfvftc-adc", case=case, latency=0.4e-3, config=cfg).metrics


def sensed(name: str) -> bool:
    """Does the run behind ``name`` measure through the quantising sensor? The default
    axis's runs ("valve ...") do ([sensors]); the paper's setup ("ideal ...") does not."""
    return name.startswith("valve")


def figure_of(metrics: dict[str, float], name: str = "") -> Figure:
    """The figure a run's metrics pin: a limit cycle when u swings by volts per sample."""
    if metrics["du_rms_after_1s"] >= LIMIT_CYCLE_DU_MIN:
        return LimitCycle(metrics["rms"], round(metrics["du_rms_after_1s"], 3),
                          round(metrics["saturated_fraction"], 3))
    return Smooth(metrics["rms"], SENSED_REL if sensed(name) else SMOOTH_REL)


def source(figure: Figure) -> str:
    """``figure`` as it is written in ``FIGURES``."""
    if isinstance(figure, Smooth):
        rel = "" if figure.rel == SMOOTH_REL else ", SENSED_REL"
        return f"Smooth({figure.rms!r}{rel})"
    return (f"LimitCycle({figure.rms!r}, {figure.du_rms_after_1s:.3f}, "
            f"{figure.saturated_fraction:.3f})")


def main() -> int:
    """Print ``FIGURES`` recomputed on this machine, in this file's structure."""
    print("FIGURES: dict[str, Figure] = {")
    for name in FIGURES:
        print(f"    {name!r}: {source(figure_of(recompute(name), name))},")
    print("}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
