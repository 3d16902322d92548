"""The cascaded AESO alone, fed the true plant signals, converges (eq. 11-15)."""

from __future__ import annotations

import numpy as np

from ehs_rt.control.aeso import aeso_advance
from ehs_rt.control.schedule import sigma
from ehs_rt.physics import DisturbanceParams, Plant, PlantParams
from ehs_rt.physics.model import f2


def test_observer_alone_converges_on_true_signals():
    p = PlantParams()
    plant = Plant(p, DisturbanceParams())
    row = plant.params[0]
    T = 1e-3
    Bm, theta1 = p.B / p.m, p.theta1
    est = [0.0] * 5  # x1^, x2^, xe1^, x3^, xe2^ all start at 0
    n = 10_000
    err2 = np.empty(n)
    errd = np.empty(n)
    x2 = np.empty(n)
    d1 = np.empty(n)
    t = np.arange(n) * T
    u = np.empty(1)
    for k in range(n):
        u[0] = 2.0 * np.sin(1.5 * t[k]) - 0.6 * plant.x[0, 1] - 0.01 * plant.x[0, 2]  # open loop
        x1, v, x3 = plant.x[0]
        d = plant.true_disturbances()[0]
        x2[k], d1[k] = v, d[0]
        err2[k], errd[k] = v - est[1], d[0] - est[2]
        w1 = 50.0 * sigma(t[k], 1.0, 10.0, 2.0, 2.0)
        w2 = 20.0 * sigma(t[k], 1.0, 10.0, 2.0, 2.0)
        f2u = f2(x3, 1.0 if u[0] >= 0 else -1.0, row) * u[0]
        est = list(aeso_advance(est[0], est[1], est[2], est[3], est[4], x1 - est[0], x3 - est[3],
                                x3, f2u, w1, w2, Bm, theta1, T))
        plant.advance(T, u)
    late = t >= 3.0
    amp_x2 = np.max(np.abs(x2[late]))
    amp_d1 = np.max(np.abs(d1[late]))
    assert amp_x2 > 0.01 and amp_d1 > 4.0  # the signals are not trivial
    assert np.max(np.abs(err2[late])) < 0.05 * amp_x2
    assert np.max(np.abs(errd[late])) < 0.05 * amp_d1
    assert np.max(np.abs(err2[t < 0.2])) > 0.05 * amp_x2 or np.max(np.abs(errd[t < 0.2])) > 0.05 * amp_d1
