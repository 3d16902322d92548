"""The trade-off plot of docs/control.md, "Sensor noise": tracking (RMS of e1, case 1)
against command noise (``du_rms_after_1s``) as the sensor's white position noise grows,
for the shipped design (made for the default sensor), the design of each sensor
(``design_gains`` with that sensor) and the previous design (step 4 with its fast command
filter, made for a perfect sensor). 1 kHz, 0.4 ms, default axis, 10 kPa RMS per pressure,
the DBC's LSBs. Prints the table it plots.

    python tools/sensor_tradeoff.py docs/img/sensor_tradeoff.png
"""

from __future__ import annotations

import sys

from ehs_rt.axis.config import axis_config
from ehs_rt.control.gains import ControllerGains, design_gains
from ehs_rt.physics.sensor import SensorParams
from ehs_rt.physics.valve import ValveParams
from ehs_rt.sim import simulate

SIGMAS_UM = (0.0, 0.1, 0.25, 0.35, 0.5, 0.75, 1.0, 1.5, 2.0)
#: the design shipped before the sensor model (k4 T = 3.2, tau3 T = 3.7: no filtering)
PREVIOUS = ControllerGains(k1=260.0, k2=125.0, k3=42.0, omega01=100.0, delta11=0.675,
                           delta31=1.675, tau1=2250.0, tau2=2250.0, k4=3200.0, tau3=3700.0,
                           spool_model_scale=0.87, latency=0.4e-3, lookahead=0.4e-3)


def rows():
    """(label, sigma [um], rms case 1 [m], du_rms_after_1s [V]) of every run."""
    cfg = axis_config({})
    out = []
    for s_um in SIGMAS_UM:
        sensor = SensorParams(position_noise_m=s_um * 1e-6)
        own = design_gains(ValveParams(), 0.4e-3, sensor)
        for label, gains in (("shipped", cfg.gains), ("own design", own),
                             ("previous", PREVIOUS)):
            m = simulate("cfvftc-adc", case=1, latency=0.4e-3, config=cfg, gains=gains,
                         sensors=sensor).metrics
            out.append((label, s_um, m["rms"], m["du_rms_after_1s"]))
    return out


def main(argv: list[str]) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = rows()
    print("| sensor [um RMS] | shipped [m / V] | own design [m / V] | previous [m / V] |")
    print("|---|---|---|---|")
    for s_um in SIGMAS_UM:
        cells = {lab: (r, du) for lab, s, r, du in data if s == s_um}
        print(f"| {s_um:g} | " + " | ".join(f"{cells[k][0]:.2e} / {cells[k][1]:.3f}"
                                           for k in ("shipped", "own design", "previous"))
              + " |")
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for label, style in (("shipped", "o-"), ("own design", "s--"), ("previous", "^:")):
        pts = [(du, r) for lab, s, r, du in data if lab == label]
        ax.plot([p[0] for p in pts], [p[1] * 1e6 for p in pts], style, label=label)
        for (du, r), s_um in zip(pts, SIGMAS_UM):
            if label != "previous" or s_um <= 0.5:
                ax.annotate(f"{s_um:g}", (du, r * 1e6), fontsize=7, xytext=(3, 3),
                            textcoords="offset points")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("command noise du_rms_after_1s [V]")
    ax.set_ylabel("RMS of e1, case 1 [um]")
    ax.set_title("Tracking against command noise (labels: white position noise, um RMS)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(argv[0] if argv else "sensor_tradeoff.png", dpi=110)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
