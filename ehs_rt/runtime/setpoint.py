"""Setpoint frames from a supervisor as the reference: range- and rate-limited, with timeout.

The supervisor streams ``Setpoint`` (PositionRef [m], VelocityRef [m/s]); the controller
clamps the position to ``[position_min, position_max]`` and slews the reference towards it
at no more than ``max_velocity``, so a jump in the stream never becomes a jump in x1d.
Before the first frame (and on entering ACTIVE) the reference holds the measured position.
No frame for ``timeout_s`` while ACTIVE is a SETPOINT_TIMEOUT (the supervisor checks it).

Pure: the loop passes cycle numbers and the cycle's wall-clock length; no clock, no CAN.
"""

from __future__ import annotations

from ehs_rt.runtime.settings import SetpointSettings


class SetpointReference:
    """Reference that follows Setpoint frames (``[trajectory] kind = "setpoint"``).

    :param cfg: the ``[setpoint]`` table.
    :param T: control period [s] (the slew step is ``max_velocity * T``).
    :param wall_cycle_s: wall-clock length of one cycle [s] (T times the time scale), for
        the timeout, which is a property of the supervisor's stream in real time.
    """

    def __init__(self, cfg: SetpointSettings, T: float, wall_cycle_s: float) -> None:
        self.cfg = cfg
        self.T = T
        self._step = cfg.max_velocity * T
        self._timeout_cycles = max(1, int(round(cfg.timeout_s / wall_cycle_s)))
        self.target = 0.0       #: latest clamped PositionRef [m]
        self.velocity = 0.0     #: latest clamped VelocityRef [m/s]
        self.x1d = 0.0          #: reference position [m]
        self.x1d_dot = 0.0      #: reference velocity [m/s]
        self.have_target = False
        self.last_rx_cycle = 0
        self.frames = 0         #: valid Setpoint frames received

    def receive(self, k: int, position: float, velocity: float) -> None:
        """A valid Setpoint frame in cycle ``k``."""
        c = self.cfg
        self.target = min(max(position, c.position_min), c.position_max)
        self.velocity = min(max(velocity, -c.max_velocity), c.max_velocity)
        self.have_target = True
        self.last_rx_cycle = k
        self.frames += 1

    def start(self, k: int, y0: float) -> None:
        """Entering ACTIVE at cycle ``k`` with measured position ``y0`` [m] (bumpless)."""
        self.x1d = y0
        self.x1d_dot = 0.0
        if not self.have_target:
            self.target = y0
            self.velocity = 0.0
        self.last_rx_cycle = max(self.last_rx_cycle, k)

    def timed_out(self, k: int) -> bool:
        """True when no frame arrived for ``timeout_s`` (counted from the last frame or from
        entering ACTIVE, whichever is later)."""
        return k - self.last_rx_cycle > self._timeout_cycles

    def advance(self) -> None:
        """One control period: move x1d towards the target, at most ``max_velocity``."""
        d = self.target - self.x1d
        if d > self._step:
            self.x1d += self._step
            self.x1d_dot = self.cfg.max_velocity
        elif d < -self._step:
            self.x1d -= self._step
            self.x1d_dot = -self.cfg.max_velocity
        else:
            self.x1d = self.target
            self.x1d_dot = self.velocity
