"""The controller's lifecycle in the loop, in ros2_control's shape: *configure* (the
loop's :meth:`~ehs_rt.runtime.loop.ControlLoop.configure`: every code path warmed once
before t_0), *activate* by one of two named transitions the supervisor reports
(:class:`~ehs_rt.runtime.supervisor.Transition`): :meth:`Activation.start` (the first
ACTIVE, or after an operator's reset) or :meth:`Activation.recover` (after an automatic
reset), *update* (the cycle) and *deactivate* (a fault: the loop logs it and the valve gets
the safe command). :class:`Activation` also keeps the control time since ACTIVE and runs
the prediction-only steps over skipped deadlines.
"""

from __future__ import annotations

from ehs_rt.runtime.contracts import Controller
from ehs_rt.runtime.peers.sensors import SensorInputs
from ehs_rt.runtime.reference_source import ControlTime, SetpointSource, TrajectorySource
from ehs_rt.runtime.rejoin import Rejoin

__all__ = ["Activation", "PREDICT_MAX"]

#: most prediction-only steps run for one skip; a longer stall (0.2 s at 1 kHz) has long
#: tripped the valve's command watchdog and the valve-status timeout
PREDICT_MAX = 200


class Activation:
    """Start, recovery and control time of one controller.

    :param T: control period [s]; ``sync_s_per_ns``: plant seconds per wall-clock ns.
    :param ref_at_sync: the samples are taken at SYNC's send instant on a plant that moves
        with the wall clock (the reference and the samples are carried to t_k).
    """

    def __init__(self, ctrl: Controller, sensors: SensorInputs,
                 source: TrajectorySource | SetpointSource, time: ControlTime,
                 rejoin: Rejoin, T: float, sync_s_per_ns: float, ref_at_sync: bool) -> None:
        self.ctrl = ctrl
        self.sensors = sensors
        self.source = source
        self.time = time
        self.rejoin = rejoin
        self.T = T
        self.sync_s_per_ns = sync_s_per_ns
        self.ref_at_sync = ref_at_sync
        self.k_active = 0               #: deadline of the ACTIVE cycle
        self.n_active = 0               #: cycles run before it
        self.i0_active = 0              #: its control-time index
        self.skip_predicted = 0         #: prediction-only steps run for skipped deadlines

    def configure(self) -> None:
        """One controller step (then a reset) and the reference, before t_0."""
        c = self.ctrl
        c.y_in[0] = c.x3_in[0] = 0.0
        c.have_y_in[0] = c.have_x3_in[0] = True
        c.step_in_place()
        c.reset(c.y_in, c.x3_in)
        self.source.warm_up()

    # ---- control time -------------------------------------------------------------------
    def index(self, k: int, cycles: int) -> int:
        """Control periods since the start at deadline ``k`` (:mod:`reference_source`)."""
        return self.time.index(k, cycles)

    def i_active(self, k: int, cycles: int) -> int:
        """Control periods since ACTIVE at deadline ``k``."""
        return self.time.index(k, cycles) - self.i0_active

    def t_row(self, k: int, cycles: int) -> float:
        """Control time of cycle k as the recording's ``t`` [s]."""
        return self.time.index(k, cycles) * self.T

    def t_active(self, k: int, cycles: int) -> float:
        """Control time since ACTIVE [s]: deadlines x T (a real plant moves on during
        skipped deadlines), or cycles run x T (``reference_time = "cycle"``: a lockstep
        emulator's plant advances one T per SYNC, and a skipped deadline sends none)."""
        return self.i_active(k, cycles) * self.T

    def reference(self, k: int, cycles: int) -> tuple[float, float]:
        """Reference of deadline k on the controller's grid (only in ACTIVE)."""
        return self.source.at(self.i_active(k, cycles))

    # ---- the two ways into ACTIVE -------------------------------------------------------
    def start(self, k: int, cycles: int, sync_late_ns: int) -> None:
        """Bumpless start: observers seeded from the measured state, reference offset so it
        starts at the measured position, gain schedule time from now."""
        s, ctrl = self.sensors, self.ctrl
        ctrl.y_in[0] = s.y
        ctrl.x3_in[0] = s.x3
        ctrl.reset(ctrl.y_in, ctrl.x3_in)
        self.k_active = k
        self.n_active = cycles
        self.i0_active = self.index(k, cycles)
        late_s = sync_late_ns * self.sync_s_per_ns if self.ref_at_sync else 0.0
        self.source.start(k, s.y, late_s)

    def recover(self, k: int, cycles: int, sync_late_ns: int) -> None:
        """ACTIVE again after an automatic reset: the observers seeded from the measured
        state as an equilibrium under the held command, the gain schedule's time and the
        trajectory going on in the run's time, with an offset that starts at the axis and
        decays (:mod:`ehs_rt.runtime.rejoin`)."""
        s, ctrl, rejoin = self.sensors, self.ctrl, self.rejoin
        r, to_s = s.y_recent, self.sync_s_per_ns
        v = rejoin.velocity(r.values[-2], r.instants[-2] * to_s, r.values[-1],
                            r.instants[-1] * to_s)
        # the position on the controller's t_k grid (see "deadline time" in the loop)
        y = s.y - sync_late_ns * to_s * v if self.ref_at_sync else s.y
        ctrl.y_in[0] = y
        ctrl.x3_in[0] = s.x3
        ctrl.reset(ctrl.y_in, ctrl.x3_in, ctrl.t)
        rejoin.seed(ctrl, v, s.x3)
        if self.source.follows_setpoints:
            self.source.start(k, s.y, 0.0)
            return
        rejoin.left = 0
        x1d, x1d_dot = self.reference(k, cycles)
        x1d_ddot = (self.reference(k + 1, cycles)[1] - x1d_dot) / self.T
        rejoin.start(self.i_active(k, cycles), y, v, x1d, x1d_dot, x1d_ddot)

    # ---- skipped deadlines --------------------------------------------------------------
    def predict(self, i0: int, n: int, cycles: int, t_i: int, period_ns: int,
                held: tuple[float, float, int]) -> None:
        """Prediction-only controller steps for the skipped deadlines ``i0 .. i0 + n - 1``
        (at most :data:`PREDICT_MAX`; ``t_i`` [ns]: the first one's deadline): no
        innovation (``have_y = have_x3 = False``), the command filters and the gain
        schedule advance one T each, and the controller's previous command is the one the
        plant held in that period: ``held = (u_sent [V], u_before [V], t_sent [ns])``, the
        last one sent, or the one before it for the periods that began before it went out
        (a stall between SYNC and the command). The computed commands were never sent."""
        ctrl = self.ctrl
        ctrl.have_y_in[0] = ctrl.have_x3_in[0] = False
        u_sent, u_before, t_cmd = held
        n = min(n, PREDICT_MAX)
        for i in range(i0, i0 + n):
            x1d, x1d_dot = self.reference(i, cycles)
            ctrl.x1d_in[0] = x1d
            ctrl.x1d_dot_in[0] = x1d_dot
            ctrl.u[0] = u_sent if t_cmd <= t_i else u_before  # the step's previous command
            ctrl.hold_in[0] = 1.0  # and it holds the valve: nothing is sent for this one
            ctrl.step_in_place()
            ctrl.hold_in[0] = 0.0
            t_i += period_ns
        ctrl.u[0] = u_sent
        self.skip_predicted += n
