"""The loop's Controller protocol is what the controllers are: every member it names exists
on the controllers of make_controller and on the identification experiment's, with a
signature that accepts the loop's calls (a drifted protocol hid a missing ``hold_in`` and
a ``reset`` without ``t0``)."""

from __future__ import annotations

import inspect

import numpy as np
import pytest

from ehs_rt.commission.excitation import ExcitationController
from ehs_rt.commission.experiment import identify_settings
from ehs_rt.control import make_controller
from ehs_rt.physics.params import PlantParams
from ehs_rt.runtime.contracts import Controller


def _protocol_members() -> tuple[set[str], dict[str, inspect.Signature]]:
    fields = set(Controller.__annotations__)
    methods = {name: inspect.signature(getattr(Controller, name))
               for name in ("reset", "step_in_place")}
    return fields | {"t"}, methods


def _controllers():
    yield "cfvftc-adc", make_controller("cfvftc-adc")
    yield "pid", make_controller("pid")
    yield "excitation", ExcitationController(identify_settings({}), 1e-3, PlantParams())


@pytest.mark.parametrize("name,ctrl", list(_controllers()), ids=lambda x: x if isinstance(x, str) else "")
def test_every_controller_has_the_protocols_members(name, ctrl):
    fields, methods = _protocol_members()
    assert isinstance(ctrl, Controller)
    for f in sorted(fields - {"t"}):
        value = getattr(ctrl, f)
        assert isinstance(value, np.ndarray) and value.shape == (1,), (name, f)
    assert isinstance(ctrl.t, float)
    for m, proto in methods.items():
        real = inspect.signature(getattr(ctrl, m))
        want = [p for p in proto.parameters if p != "self"]
        assert list(real.parameters) == want, (name, m, real)
        for p in want:
            assert (real.parameters[p].default is inspect.Parameter.empty) == \
                (proto.parameters[p].default is inspect.Parameter.empty), (name, m, p)


def test_the_check_sees_a_drifted_controller():
    class Drifted:
        u = x2_hat = xe1_hat = x3_hat = xe2_hat = e1 = np.zeros(1)
        y_in = x3_in = x1d_in = x1d_dot_in = have_y_in = have_x3_in = np.zeros(1)
        t = 0.0

        def reset(self, y0, x3_0):  # no t0
            pass

        def step_in_place(self):
            return self.u

    assert not isinstance(Drifted(), Controller)  # no hold_in
    real = inspect.signature(Drifted().reset)
    assert list(real.parameters) != ["y0", "x3_0", "t0"]


def test_a_controller_resets_with_the_schedule_time_kept():
    for _, ctrl in _controllers():
        ctrl.reset(np.zeros(1), np.zeros(1), 0.25)
        assert ctrl.t == pytest.approx(0.25), type(ctrl).__name__
