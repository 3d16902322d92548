"""Bumpless return to ACTIVE after an automatic reset: seed the observers from the
measurements as an equilibrium under the held command, keep the gain schedule's time, and
rejoin the trajectory.

After a fault the valve held its spool (HOLD, or the fail-safe position) while the axis
kept moving on its oil column (here for tens of ms), so at the return the axis is
neither at rest nor on the reference. :meth:`Rejoin.seed` (after ``Controller.reset`` with
the schedule's time kept, which seeds x1^ = y and x3^ = x3) takes the measured velocity v for x2^ (difference of the
last two LVDT samples over their sample instants) and sets the disturbance estimates so
that the measured state is an equilibrium of the observer model under the held command
u_h (x2^' = 0: xe1^ = Bm v - x3; x3^' = 0: xe2^ = theta1 v - f2(x3, u_h) u_h); the
observers then converge from there. The reference keeps the run's time base (the
trajectory goes on where it is) plus an offset delta(t) = (a + b t + c t^2) exp(-t / tau)
that makes it start at the measured position and velocity with no acceleration (the
equilibrium the seeds describe) and decays to zero (``tau`` = :data:`REJOIN_TAU_S`). With
e1 = e2 = e3 = 0 and the seeds the first command of the law (26, 30, 34) is the held one,
and the reference's acceleration does not step in the cycles after it (a step of 1 m/s^2
in x1d'' is a step of about 1.5 V in u through the command filters' derivatives).

An operator's reset still starts the run again (the observers seeded at rest, the
trajectory from its beginning at the measured position).
"""

from __future__ import annotations

import math

from ehs_rt.physics.model import f2
from ehs_rt.physics.params import PlantParams, pack_params

#: time constant [s] of the rejoin offset's decay
REJOIN_TAU_S = 0.1
#: the offset ends once it and its rate are below these [m, m/s]: cutting it while it
#: is larger steps the reference (a 23 um step at 10 tau drove the spool step into +-10 V
#: and the valve's spool monitor into SPOOL_STUCK)
REJOIN_END_M, REJOIN_END_M_S = 1e-10, 1e-9


class Rejoin:
    """The velocity of two position samples, the equilibrium seed and the decaying
    reference offset of one axis (no allocation per cycle).

    :param model: the controller's nominal plant (Bm = B/m, theta1, f2).
    :param T: control period [s].
    :param hold_v: the command the valve holds before ACTIVE [V] (HOLD's setpoint).
    """

    def __init__(self, model: PlantParams, T: float, hold_v: float,
                 tau_s: float = REJOIN_TAU_S) -> None:
        self.Bm = model.B / model.m
        self.theta1 = model.theta1
        self._p = pack_params(model)[0]
        self.hold_v = hold_v
        self.T = T
        self.tau = tau_s
        self._n_decay = int(math.ceil(10.0 * tau_s / T))
        self.left = 0          #: cycles the offset lasts (0: no rejoin running)
        self.i0 = 0            #: trajectory index the rejoin started at
        self.a = self.b = self.c = 0.0  #: delta(t) = (a + b t + c t^2) exp(-t / tau)

    @staticmethod
    def velocity(y_prev: float, t_prev: float, y_last: float, t_last: float) -> float:
        """The velocity of two position samples [m] at plant times [s] (the loop keeps the
        last two fresh ones); 0 without two samples."""
        dt = t_last - t_prev
        v = (y_last - y_prev) / dt if dt > 0.0 and t_prev > 0.0 else 0.0
        return v if math.isfinite(v) else 0.0

    def seed(self, ctrl, v: float, x3: float) -> None:
        """After ``ctrl.reset(y, x3)``: x2^ = v [m/s] and the disturbance estimates that
        make the measured state an equilibrium under the held command (see the module)."""
        u_h = self.hold_v
        ctrl.x2_hat[0] = v
        ctrl.xe1_hat[0] = self.Bm * v - x3
        ctrl.xe2_hat[0] = self.theta1 * v - f2(x3, 1.0 if u_h >= 0.0 else -1.0, self._p) * u_h

    def start(self, i0: int, y: float, v: float, x1d: float, x1d_dot: float,
              x1d_ddot: float) -> None:
        """Begin the offset at trajectory index ``i0`` where the reference is (x1d [m],
        x1d_dot [m/s], x1d_ddot [m/s^2]) and the axis is (y [m], v [m/s], at rest on its
        course: no acceleration)."""
        tau = self.tau
        self.i0 = i0
        self.a = y - x1d                                # delta(0)
        self.b = (v - x1d_dot) + self.a / tau           # delta'(0) = v - x1d'
        self.c = 0.5 * (-x1d_ddot + 2.0 * self.b / tau - self.a / tau**2)  # delta''(0) = -x1d''
        self.left = self._cycles_to_end()

    def _cycles_to_end(self) -> int:
        """Cycles until the offset and its rate are negligible (at least ten tau, at
        most a hundred: exp(-100) of any offset a stall leaves is far below a nanometre)."""
        tau, n = self.tau, self._n_decay
        while n < 10 * self._n_decay:
            t = n * self.T
            e = math.exp(-t / tau)
            poly = self.a + (self.b + self.c * t) * t
            rate = (self.b + 2.0 * self.c * t - poly / tau) * e
            if abs(poly * e) < REJOIN_END_M and abs(rate) < REJOIN_END_M_S:
                break
            n += max(1, self._n_decay // 10)
        return n

    def add(self, i: int, x1d: float, x1d_dot: float) -> tuple[float, float]:
        """The reference at trajectory index ``i`` with the offset (while it runs)."""
        j = i - self.i0
        if j >= self.left or j < 0:
            self.left = 0
            return x1d, x1d_dot
        t = j * self.T
        e = math.exp(-t / self.tau)
        poly = self.a + (self.b + self.c * t) * t
        return x1d + poly * e, x1d_dot + (self.b + 2.0 * self.c * t - poly / self.tau) * e
