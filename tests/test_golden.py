"""Golden figures: every RMS figure of the README's tables, recomputed and held to 1e-3
relative (so a change to an equation, a gain or the plant shows up here first), and each
one present in the README as it is printed there (three significant digits)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from ehs_rt.axis.config import axis_config
from ehs_rt.control import paper_gains
from ehs_rt.sim import simulate
from ehs_rt.sim.reproduce import paper_axis

README = (Path(__file__).resolve().parents[1] / "README.md").read_text()

#: name -> RMS of e1 [m], as `ehs-rt sim` / `ehs-rt reproduce` print them (20 s / 10 s)
GOLDEN = {
    'ideal case1 cfvftc-adc shipped': 3.186890247842773e-06,
    'ideal case1 cfvftc-adc paper': 1.0157020459678998e-05,
    'ideal case1 cfvftc-dc shipped': 3.0855697578806604e-05,
    'ideal case1 cfvftc-dc paper': 3.0271209110636696e-05,
    'ideal case1 cftc shipped': 4.652349498458594e-05,
    'ideal case1 cftc paper': 3.581484759847083e-05,
    'ideal case1 pid shipped': 0.0003631126086531927,
    'ideal case1 latency 0.0 shipped': 3.186890247842773e-06,
    'ideal case1 latency 0.0 paper': 1.0157020459678998e-05,
    'ideal case1 latency 0.2 shipped': 3.186899756987094e-06,
    'ideal case1 latency 0.2 paper': 1.3622781001166533e-05,
    'ideal case1 latency 0.4 shipped': 3.1869167379284116e-06,
    'ideal case1 latency 0.4 paper': 0.0006319592210631098,
    'ideal case1 latency 0.6 shipped': 3.1869725606916487e-06,
    'ideal case1 latency 0.6 paper': 0.0014023395149419607,
    'ideal case1 latency 0.7 shipped': 3.1874856080733754e-06,
    'ideal case1 latency 0.7 paper': 0.0015978344045806804,
    'valve case1 latency 0.0': 3.4739374624819804e-06,
    'valve case1 latency 0.2': 3.4743904131614686e-06,
    'valve case1 latency 0.4': 3.474953576668801e-06,
    'valve case1 latency 0.6': 3.4757155151724323e-06,
    'valve case1 latency 0.8': 3.4768524809555532e-06,
    'valve case1 latency 1.0': 3.4786745712689914e-06,
    'valve case1 static design': 0.02796932339242861,
    'ideal case2 cfvftc-adc shipped': 6.664777698017737e-06,
    'ideal case2 cfvftc-adc paper': 1.5916947392156097e-05,
    'ideal case2 cfvftc-dc shipped': 3.282111325510502e-05,
    'ideal case2 cfvftc-dc paper': 3.163085310052635e-05,
    'ideal case2 cftc shipped': 4.548108775760536e-05,
    'ideal case2 cftc paper': 3.513885202872086e-05,
    'ideal case2 pid shipped': 0.000548685658917077,
    'ideal case2 latency 0.0 shipped': 6.664777698017737e-06,
    'ideal case2 latency 0.0 paper': 1.5916947392156097e-05,
    'ideal case2 latency 0.2 shipped': 6.664806617403394e-06,
    'ideal case2 latency 0.2 paper': 1.8084728371543264e-05,
    'ideal case2 latency 0.4 shipped': 6.6648576232919736e-06,
    'ideal case2 latency 0.4 paper': 0.0006023884521650266,
    'ideal case2 latency 0.6 shipped': 6.665003662784284e-06,
    'ideal case2 latency 0.6 paper': 0.001671553335088501,
    'ideal case2 latency 0.7 shipped': 6.665332853181748e-06,
    'ideal case2 latency 0.7 paper': 0.0019519931464302722,
    'valve case2 latency 0.0': 4.9592105496083915e-06,
    'valve case2 latency 0.2': 4.96107102458671e-06,
    'valve case2 latency 0.4': 4.963381167818282e-06,
    'valve case2 latency 0.6': 4.966354680878944e-06,
    'valve case2 latency 0.8': 4.9704814057878045e-06,
    'valve case2 latency 1.0': 4.97698317439319e-06,
    'valve case2 static design': 0.021062831622750595,
}


def recompute(name: str) -> float:
    """The run behind one golden figure (the name says which)."""
    words = name.split()
    case = int(words[1][-1])
    if words[0] == "ideal":  # the paper's static valve: reproduce's setup
        paper = words[-1] == "paper"
        gains = paper_gains() if paper else None
        if words[2] == "latency":
            return simulate("cfvftc-adc", case=case, latency=float(words[3]) * 1e-3,
                            config=paper_axis(), gains=gains).metrics["rms"]
        return simulate(words[2], case=case, config=paper_axis(), gains=gains).metrics["rms"]
    if words[2] == "latency":  # the default axis: the 150 Hz spool and the shipped design
        return simulate("cfvftc-adc", case=case, latency=float(words[3]) * 1e-3).metrics["rms"]
    cfg = axis_config({"model": {"spool_model": "ideal"}})  # the static-valve design on it
    return simulate("cfvftc-adc", case=case, latency=0.4e-3, config=cfg).metrics["rms"]


@pytest.mark.parametrize("name", list(GOLDEN))
def test_golden_rms(name):
    assert recompute(name) == pytest.approx(GOLDEN[name], rel=1e-3)


#: the golden figures the README prints (the rest are docs/control.md's)
IN_README = [n for n in GOLDEN if not (n.startswith("valve") and "latency" in n)
             or n.endswith(("latency 0.0", "latency 0.4", "latency 1.0"))]


@pytest.mark.parametrize("name", IN_README)
def test_readme_prints_the_golden_figure(name):
    printed = f"{GOLDEN[name]:.2e}"
    assert re.search(re.escape(printed) + r"(?![0-9])", README), (name, printed)
