"""The safety supervisor: controller states, fault detection, the valve command to send.

States (docs/design.md, "Safety"; ``Controller_Status.State`` of the DBC)::

    INIT --sensors fresh, valve healthy--> READY --auto start / start()--> ACTIVE
      ^                                     |  ^                             |
      +------------ sensors stale ----------+  +---- reset (EStop RESET, ----+--> FAULT (latched)
                                                      CLI) from FAULT

After an unclean exit of the last run the daemon calls :meth:`Supervisor.block_start`: the
valve stays DISABLED (no R pulse, no ACTIVE, whatever ``auto_start`` says) until a reset
request (EStop RESET, SIGUSR1), which then starts it as a normal start-up does.

Every fault latches FAULT with its code (``Controller_Status.FaultCode``) and the valve's
safe command (HOLD with the hold setpoint, or DISABLED) is what :meth:`Supervisor.command`
returns from that cycle on; the loop asks for the command after the checks of the cycle,
so the safe command goes out in the same cycle as the detection.

With ``[safety] auto_reset`` a latched fault of :data:`AUTO_RESETTABLE` is reset by the
supervisor itself once its cause has cleared (sensors fresh for ``ready_cycles``, a
Valve_Status since the fault with a fault code of :data:`RESETTABLE_VALVE_CODES`, no
overrun in the last cycle, the reject bucket at half its budget or less): the same path
as an operator's reset (R-bit pulse, READY, HOLD for ``arm_cycles``, ACTIVE), at most
``auto_reset_per_minute`` times in any 60 s; beyond that, and after an ESTOP, a stroke or
pressure limit, a non-finite step or a valve fault code that needs an operator, the
fault stays latched until an operator's reset (:attr:`Supervisor.keep_latched` says why).

The plausibility monitors (:mod:`ehs_rt.runtime.plausibility`: :meth:`check_position`,
:meth:`check_pressure`, ACTIVE only) latch their own faults (:data:`PLAUSIBILITY`). Who may
clear what (docs/safety.md): an operator's reset (SIGUSR1, :meth:`request_reset`) any
fault; an EStop RESET frame only :data:`BUS_RESETTABLE` (plus :data:`LIMITS` with ``[safety]
bus_reset_clears_limits``), for every fault latched since the last accepted reset. The R
pulse never goes out over a valve fault code outside :data:`RESETTABLE_VALVE_CODES`
without an accepted reset (:attr:`valve_wait` says why), and the start-up pulse waits for
the valve's first Valve_Status. The reject bucket is capped at ``e2e_budget + 1``:
:meth:`waiting_for` says what a latch waits for and how long.

Pure and O(1) per cycle: no I/O, no clock, no allocation. Times are cycle numbers in the
time base of the plant the supervisor watches: the deadline index for a plant that moves
with the wall clock, the count of cycles run for a lockstep plant (one period per SYNC,
so a stall of the controller is no time at all for it); every timeout counts in them.
"""

from __future__ import annotations

from enum import IntEnum

from ehs_rt.can.cia408 import ControlWord
from ehs_rt.can.cia408 import DeviceState as ValveState
from ehs_rt.can.cia408 import ValveFaultCode
from ehs_rt.runtime.plausibility import NONE, Plausibility
from ehs_rt.runtime.settings import LimitsSettings, SafetySettings


#: cycles after an R-bit pulse during which Valve_Status may still show the old latched fault
_PULSE_SETTLE = 3
#: in INIT, a valve that still reports a latched fault gets another R pulse this often
_REPULSE_CYCLES = 100
#: ``auto_reset_per_minute`` counts the automatic resets in this much control time [s]
RESET_WINDOW_S = 60.0


class State(IntEnum):
    """Controller state, as ``Controller_Status.State`` in the DBC."""

    INIT = 0
    READY = 1
    ACTIVE = 2
    FAULT = 3


class Transition(IntEnum):
    """What :meth:`Supervisor.update` tells the loop to do this cycle (falsy: nothing)."""

    NONE = 0
    START = 1      #: go ACTIVE from the start, or after an operator's reset
    RECOVER = 2    #: go ACTIVE again after an automatic reset (rejoin the run)


class Fault(IntEnum):
    """Controller fault code, as ``Controller_Status.FaultCode`` in the DBC."""

    NONE = 0
    SENSOR_TIMEOUT = 1
    E2E_BUDGET = 2
    STROKE_LIMIT = 3
    PRESSURE_LIMIT = 4
    VALVE_FAULT = 5
    OVERRUN_BUDGET = 6
    NON_FINITE = 7
    SETPOINT_TIMEOUT = 8
    ESTOP = 9
    POSITION_FROZEN = 10
    POSITION_INNOVATION = 11
    FOLLOWING_ERROR = 12
    PRESSURE_FROZEN = 13
    PRESSURE_IMPLAUSIBLE = 14


#: faults ``[safety] auto_reset`` may reset once their cause has cleared; the others
#: (ESTOP, STROKE_LIMIT, PRESSURE_LIMIT, NON_FINITE, SETPOINT_TIMEOUT) need an operator
AUTO_RESETTABLE = frozenset({Fault.SENSOR_TIMEOUT, Fault.E2E_BUDGET, Fault.VALVE_FAULT,
                             Fault.OVERRUN_BUDGET})
#: the plausibility monitors' faults (:mod:`ehs_rt.runtime.plausibility`): a sensor whose
#: value cannot be believed; an operator at the axis must look (SIGUSR1), never the bus
PLAUSIBILITY = frozenset({Fault.POSITION_FROZEN, Fault.POSITION_INNOVATION,
                          Fault.FOLLOWING_ERROR, Fault.PRESSURE_FROZEN,
                          Fault.PRESSURE_IMPLAUSIBLE})
#: the limits: an EStop RESET frame clears them only with ``[safety] bus_reset_clears_limits``
LIMITS = frozenset({Fault.STROKE_LIMIT, Fault.PRESSURE_LIMIT})
#: faults an EStop RESET frame from the bus may clear (docs/safety.md, "Who may clear
#: what"); the others (:data:`PLAUSIBILITY`, :data:`LIMITS` unless configured) need SIGUSR1
BUS_RESETTABLE = frozenset(Fault) - PLAUSIBILITY - LIMITS - {Fault.NONE}
#: valve fault codes an automatic R-bit pulse may clear: its command watchdog (the
#: controller was silent or garbled); SPOOL_STUCK, ESTOP, INTERNAL need an operator
RESETTABLE_VALVE_CODES = frozenset({ValveFaultCode.NONE, ValveFaultCode.COMMAND_WATCHDOG,
                                    ValveFaultCode.COMMAND_E2E})
#: valve fault codes an EStop RESET frame may clear (its own EStop chain); SPOOL_STUCK and
#: INTERNAL need SIGUSR1
BUS_RESETTABLE_VALVE_CODES = RESETTABLE_VALVE_CODES | {ValveFaultCode.ESTOP}


def valve_code_name(code: int) -> str:
    """``Valve_Status.FaultCode`` by its DBC name (the number if it has none)."""
    try:
        return ValveFaultCode(code).name
    except ValueError:
        return str(code)


class EStopCommand(IntEnum):
    """``EStop.Command``."""

    NONE = 0
    STOP = 1
    RESET = 2


class Supervisor:
    """State machine and fault checks of one controller (all axes share one state).

    Per cycle the loop calls, in this order: :meth:`sensors` (which samples arrived),
    :meth:`check_measurements` (limits), the event methods as frames arrive
    (:meth:`valve_status`, :meth:`estop`, :meth:`rejects`), :meth:`update` (transitions;
    returns True on the cycle the loop must seed the controller and go ACTIVE), then after
    the step :meth:`check_step` and finally :meth:`command` for the Valve_Command.
    """

    def __init__(self, safety: SafetySettings, limits: LimitsSettings, cycle_s: float) -> None:
        self.safety = safety
        self.limits = limits
        self.state = State.INIT
        self.fault = Fault.NONE
        self.fault_cycle = -1          #: cycle number the latched fault was detected in
        self.fault_count = 0           #: faults entered since start
        self.last_fault = Fault.NONE   #: the most recent fault (kept after reset)
        self.missing_y = safety.max_missing + 1  #: consecutive cycles without a valid position
        self.missing_p = safety.max_missing + 1  #: consecutive cycles without a valid pressure
        self.predicted = 0             #: cycles run on prediction (no innovation), total
        self.fresh = 0                 #: consecutive cycles with neither sensor timed out
        self.reject_bucket = 0.0       #: leaky bucket of rejected frames
        self.valve_device = -1         #: last DeviceState from Valve_Status (-1: none yet)
        self.valve_code = 0            #: last FaultCode from Valve_Status
        self.valve_seen_cycle = -1     #: cycle of the last Valve_Status
        self.reset_cycle = 0           #: cycle of the last reset pulse (R bit)
        self.arm_left = 0              #: HOLD cycles left before ACTIVE
        self.auto_resets = 0           #: latched faults reset by auto_reset since start
        self.keep_latched = ""         #: why the latched fault waits for an operator ("": it may not)
        self._overrun_run = 0          #: consecutive overruns, as last reported
        n_resets = safety.auto_reset_per_minute
        self._reset_log = [-(10**15)] * n_resets  #: cycles of the last automatic resets (ring)
        self._reset_i = 0
        self._reset_window = int(round(RESET_WINDOW_S / cycle_s))
        self._reset_requested = False
        self._entry = Transition.START   #: how the next ACTIVE is entered
        self._start_requested = safety.auto_start
        self._valve_timeout_cycles = max(1, int(round(safety.valve_status_timeout_s / cycle_s)))
        self._leak = 1.0 / safety.e2e_leak_cycles
        self._safe_word = ControlWord.HOLD if safety.safe_state == "hold" else ControlWord.DISABLED
        self._pulse_pending = True     # claim the valve at start-up: clear a stale latch
        #: the last run ended uncleanly: no R pulse, no ACTIVE until a reset (block_start)
        self.start_blocked = False
        self.plausibility = Plausibility(safety, cycle_s)
        #: faults latched since the last accepted reset (bit 1 << Fault), a held start's too
        self.latched_mask = 0
        #: why the last reset request was refused ("" none): the bus may not clear it
        self.reset_refused = ""
        #: the valve reports a fault an R pulse must not clear without an operator
        #: (ESTOP, SPOOL_STUCK, INTERNAL): no pulse, no READY until a reset ("": none)
        self.valve_wait = ""
        self._operator_go = False      #: an accepted reset allows the next R pulse
        self._reset_from_bus = False
        self._bucket_cap = safety.e2e_budget + 1.0
        self._cycle_s = cycle_s

    # ---- requests from outside the loop (CLI, signals, EStop RESET) -----------------------
    def request_reset(self, from_bus: bool = False) -> None:
        """Ask to leave FAULT for READY at the next :meth:`update`: an operator's reset
        (SIGUSR1, ``from_bus`` False) clears any fault; an EStop RESET frame
        (``from_bus``) only those of :data:`BUS_RESETTABLE` (and the limits with
        ``[safety] bus_reset_clears_limits``)."""
        self._reset_requested = True
        self._reset_from_bus = from_bus

    def _bus_may_clear(self) -> str:
        """"" if an EStop RESET frame may clear what is latched, else why not."""
        allowed = BUS_RESETTABLE | (LIMITS if self.safety.bus_reset_clears_limits else set())
        for f in Fault:
            if self.latched_mask & (1 << f) and f not in allowed:
                return (f"an EStop RESET frame may not clear {f.name} (docs/safety.md); "
                        "an operator's reset (SIGUSR1) may")
        if (self.valve_seen_cycle >= 0 and self.valve_code not in BUS_RESETTABLE_VALVE_CODES
                and (self.state == State.FAULT or self.valve_wait)):
            return (f"an EStop RESET frame may not clear the valve's "
                    f"{valve_code_name(self.valve_code)}; an operator's reset (SIGUSR1) may")
        return ""

    def reset_by(self) -> str:
        """Which resets may clear what is latched now, for the operator's line."""
        if self._bus_may_clear():
            return "SIGUSR1 (an EStop RESET frame may not clear it, docs/safety.md)"
        return "EStop RESET frame or SIGUSR1"

    def _accept_reset(self) -> bool:
        """Take the pending reset request if its source may clear what is latched."""
        self._reset_requested = False
        why = self._bus_may_clear() if self._reset_from_bus else ""
        self.reset_refused = why
        if why:
            return False
        self.latched_mask = 0
        self.valve_wait = ""
        self._operator_go = True
        return True

    def block_start(self, latched: Fault = Fault.NONE) -> None:
        """Keep the valve DISABLED until a reset request (EStop RESET, SIGUSR1), whatever
        ``auto_start`` says: the daemon calls this when the last run ended uncleanly or
        ended with ``latched`` latched (then only a reset that may clear that fault
        releases it, :data:`BUS_RESETTABLE`). No R pulse either, so a fault the valve
        latched meanwhile stays on the bus for the operator to see; the reset then claims
        the valve as a normal start does."""
        self.start_blocked = True
        self._pulse_pending = False
        if latched != Fault.NONE:
            self.latched_mask |= 1 << latched

    def request_start(self) -> None:
        """Ask READY -> ACTIVE (what ``auto_start`` does by itself)."""
        self._start_requested = True

    # ---- per-cycle inputs -----------------------------------------------------------------
    def trip(self, fault: Fault, k: int) -> bool:
        """Latch ``fault`` (first one wins). Returns True if this call entered FAULT.

        A fault outside :data:`AUTO_RESETTABLE` keeps the latch for an operator, also when
        it comes while another fault is latched (an EStop during a valve fault)."""
        if fault not in AUTO_RESETTABLE and not self.keep_latched:
            self.keep_latched = f"{fault.name} is never reset automatically"
        self.latched_mask |= 1 << fault
        if self.state == State.FAULT:
            return False
        self.state = State.FAULT
        self.fault = fault
        self.last_fault = fault
        self.fault_cycle = k
        self.fault_count += 1
        self.arm_left = 0
        return True

    def sensors(self, k: int, have_y: bool, have_p: bool) -> None:
        """Count missing samples; beyond ``max_missing`` in ACTIVE it is SENSOR_TIMEOUT."""
        self.missing_y = 0 if have_y else self.missing_y + 1
        self.missing_p = 0 if have_p else self.missing_p + 1
        if max(self.missing_y, self.missing_p) <= self.safety.max_missing:
            self.fresh += 1
        else:
            self.fresh = 0
        if self.state == State.ACTIVE:
            if not (have_y and have_p):
                self.predicted += 1
            if max(self.missing_y, self.missing_p) > self.safety.max_missing:
                self.trip(Fault.SENSOR_TIMEOUT, k)

    def check_measurements(self, k: int, y: float, pa: float, pb: float,
                           out_of_range: bool = False) -> None:
        """Stroke and pressure limits on the latest valid samples (READY and ACTIVE; in
        FAULT a violation keeps the latch for an operator)."""
        if self.state == State.INIT:
            return
        lim = self.limits
        if out_of_range or not (lim.stroke_min <= y <= lim.stroke_max):
            self.trip(Fault.STROKE_LIMIT, k)
        elif pa > lim.pressure_max or pb > lim.pressure_max:
            self.trip(Fault.PRESSURE_LIMIT, k)

    def check_position(self, k: int, y: float, y_grid: float, x2_hat: float,
                       x1d: float, x1d_dot: float, window_s: float = 0.0) -> None:
        """ACTIVE, a fresh LVDT sample: the plausibility monitors of the position
        (:meth:`ehs_rt.runtime.plausibility.Plausibility.position`: the arguments)."""
        if self.state != State.ACTIVE:
            return
        name = self.plausibility.position(k, y, y_grid, x2_hat, x1d, x1d_dot, window_s)
        if name != NONE:
            self.trip(Fault[name], k)

    def check_pressure(self, k: int, p_a: float, p_b: float, p_s: float, x1d_dot: float,
                       x2_hat: float) -> None:
        """ACTIVE, a fresh Pressure sample [Pa]: the pressure plausibility monitors."""
        if self.state != State.ACTIVE:
            return
        name = self.plausibility.pressure(p_a, p_b, p_s, x1d_dot, x2_hat)
        if name != NONE:
            self.trip(Fault[name], k)

    def valve_status(self, k: int, device_state: int, fault_code: int) -> None:
        """A valid Valve_Status: a valve fault or watchdog trips VALVE_FAULT."""
        self.valve_device = device_state
        self.valve_code = fault_code
        self.valve_seen_cycle = k
        if self.state == State.INIT or k <= self.reset_cycle + _PULSE_SETTLE:
            return
        if fault_code not in RESETTABLE_VALVE_CODES and not self.keep_latched:
            self.keep_latched = f"the valve reports {valve_code_name(fault_code)}"
        if self.state != State.FAULT and (
            fault_code != 0 or device_state in (ValveState.FAULT_HOLD, ValveState.FAULT_DISABLED)
        ):
            self.trip(Fault.VALVE_FAULT, k)

    def estop(self, k: int, command: int) -> None:
        """EStop frame: STOP latches ESTOP in any state, RESET asks for a reset."""
        if command == EStopCommand.STOP:
            self.trip(Fault.ESTOP, k)
        elif command == EStopCommand.RESET:
            self.request_reset(from_bus=True)

    def rejects(self, k: int, n_new: int) -> None:
        """``n_new`` frames rejected this cycle (CRC, counter, length, range) into the bucket."""
        b = self.reject_bucket + n_new - self._leak
        # capped just past the budget: a burst of any length trips E2E_BUDGET and then
        # drains to half the budget (auto_reset's condition) in a bounded time
        self.reject_bucket = 0.0 if b < 0.0 else (b if b < self._bucket_cap else self._bucket_cap)
        if self.reject_bucket > self.safety.e2e_budget and self.state in (State.READY, State.ACTIVE):
            self.trip(Fault.E2E_BUDGET, k)

    def overruns(self, k: int, consecutive: int) -> None:
        """Consecutive missed deadlines; over ``overrun_budget`` in ACTIVE: OVERRUN_BUDGET."""
        self._overrun_run = consecutive
        if consecutive > self.safety.overrun_budget and self.state == State.ACTIVE:
            self.trip(Fault.OVERRUN_BUDGET, k)

    def setpoint_timeout(self, k: int) -> None:
        """The Setpoint stream stopped while following it (ACTIVE only)."""
        if self.state == State.ACTIVE:
            self.trip(Fault.SETPOINT_TIMEOUT, k)

    def check_step(self, k: int, finite: bool) -> None:
        """After the control step: a non-finite command or estimate trips NON_FINITE."""
        if not finite and self.state == State.ACTIVE:
            self.trip(Fault.NON_FINITE, k)

    # ---- transitions --------------------------------------------------------------------
    def _valve_healthy(self, k: int) -> bool:
        if not self.safety.require_valve_status:
            return True
        return (self.valve_seen_cycle > self.reset_cycle + _PULSE_SETTLE and self.valve_code == 0
                and self.valve_device not in (ValveState.FAULT_HOLD, ValveState.FAULT_DISABLED))

    def update(self, k: int) -> Transition:
        """Run the transitions of cycle ``k``. Returns START or RECOVER when the loop must
        go ACTIVE now (seed the observers, offset the reference; START restarts the gain
        schedule's t, RECOVER after an automatic reset rejoins the run), else NONE."""
        st = self.state
        if st == State.FAULT:
            if self._reset_requested and self._accept_reset():
                self._leave_fault()
                self.start_blocked = False  # the operator's reset is the go, as at start
                self.reject_bucket = 0.0  # the operator acknowledged the rejects too
                self._entry = Transition.START
            elif self.safety.auto_reset and self._cause_cleared(k):
                oldest = self._reset_log[self._reset_i]
                if k - oldest < self._reset_window:
                    n = len(self._reset_log)
                    self.keep_latched = (f"{n} automatic reset{'s' if n > 1 else ''} in the "
                                         f"last {RESET_WINDOW_S:g} s")
                    return Transition.NONE
                self._reset_log[self._reset_i] = k
                self._reset_i = (self._reset_i + 1) % len(self._reset_log)
                self.auto_resets += 1
                self._leave_fault()
                self._entry = Transition.RECOVER
            return Transition.NONE
        if self._reset_requested and (self.start_blocked or self.valve_wait):
            # the operator's go after an unclean or latched exit, or for a valve that
            # reports a fault only an operator may clear: claim the valve (R pulse) first;
            # READY and ACTIVE follow as at a normal start, after a healthy Valve_Status
            if self._accept_reset():
                self.start_blocked = False
                self._pulse_pending = True
            return Transition.NONE
        self._reset_requested = False
        if st == State.ACTIVE:
            if (self.safety.require_valve_status
                    and k - self.valve_seen_cycle > self._valve_timeout_cycles):
                self.trip(Fault.VALVE_FAULT, k)
            return Transition.NONE
        # INIT or READY
        ready = self.fresh >= self.safety.ready_cycles and self._valve_healthy(k)
        if st == State.INIT:
            if ready:
                self.state = State.READY
            return Transition.NONE
        if self.fresh == 0:  # READY, a sensor timed out: back to INIT (not a fault, loop open)
            self.state = State.INIT
            self.arm_left = 0
            return Transition.NONE
        if not ready or not self._start_requested or self.start_blocked:
            return Transition.NONE
        if self.arm_left == 0:
            self.arm_left = self.safety.arm_cycles + 1
        self.arm_left -= 1
        if self.arm_left > 0:
            return Transition.NONE
        self.state = State.ACTIVE
        self.plausibility.start()
        return self._entry

    def _leave_fault(self) -> None:
        """FAULT -> READY: the R-bit pulse is next, then HOLD and ACTIVE as at start-up."""
        self.state = State.READY
        self.fault = Fault.NONE
        self.keep_latched = ""
        self._pulse_pending = True

    def _cause_cleared(self, k: int) -> bool:
        """May the latched fault be reset without an operator (``auto_reset``)? Its kind is
        resettable and nothing since asked for an operator; the sensors are fresh again
        (``ready_cycles``); the valve reported since the fault, recently, with a code a
        pulse may clear; no overrun in the last cycle; the reject bucket at half or less."""
        if self.keep_latched or self.fresh < self.safety.ready_cycles:
            return False
        if self.safety.require_valve_status and not (
                self.valve_seen_cycle >= self.fault_cycle
                and k - self.valve_seen_cycle <= self._valve_timeout_cycles
                and self.valve_code in RESETTABLE_VALVE_CODES):
            return False
        return self._overrun_run == 0 and self.reject_bucket <= 0.5 * self.safety.e2e_budget

    def _may_pulse(self) -> bool:
        """May the pending R pulse go out now? Not before the valve has reported once
        (``require_valve_status``): its latch may need an operator. Never over a valve
        fault code outside :data:`RESETTABLE_VALVE_CODES` (ESTOP, SPOOL_STUCK, INTERNAL)
        without an accepted reset: the pulse is dropped and :attr:`valve_wait` says why."""
        if self._operator_go:
            return True
        if self.valve_seen_cycle < 0:
            return not self.safety.require_valve_status
        if self.valve_code in RESETTABLE_VALVE_CODES:
            return True
        self._pulse_pending = False
        name = valve_code_name(self.valve_code)
        bus = " or an EStop RESET frame" if self.valve_code in BUS_RESETTABLE_VALVE_CODES else ""
        self.valve_wait = (f"the valve reports {name}, which only an operator may clear: "
                           f"DISABLED until a reset (SIGUSR1{bus})")
        return False

    def waiting_for(self) -> str:
        """What the latched fault (or the held start) waits for and how long, for the
        operator's line and the summary ("" when nothing is latched or held). Called by
        the reporter and at the end, never in the cycle (it builds a string)."""
        if self.state != State.FAULT:
            if self.start_blocked:
                return "the start is held until a reset (SIGUSR1 or an EStop RESET frame)"
            return self.valve_wait
        refused = f" (a reset was refused: {self.reset_refused})" if self.reset_refused else ""
        if self.keep_latched:
            return self.keep_latched + refused
        if not self.safety.auto_reset:
            return "auto_reset is off" + refused
        s = self.safety
        cycle_s = self._cycle_s
        half = 0.5 * s.e2e_budget
        if self.reject_bucket > half:
            left = (self.reject_bucket - half) * s.e2e_leak_cycles
            return (f"auto_reset waits for the reject bucket to drain to {half:g} (now "
                    f"{self.reject_bucket:.1f}): {left * cycle_s:.2f} s more if no frame is "
                    "rejected meanwhile")
        if self.fresh < s.ready_cycles:
            return (f"auto_reset waits for both sensors fresh for {s.ready_cycles} cycles "
                    f"(now {self.fresh})")
        if s.require_valve_status and self.valve_seen_cycle < self.fault_cycle:
            return "auto_reset waits for a Valve_Status since the fault"
        if s.require_valve_status and self.valve_code not in RESETTABLE_VALVE_CODES:
            return (f"auto_reset waits for the valve to report a fault a pulse may clear "
                    f"(now {valve_code_name(self.valve_code)})")
        if self._overrun_run:
            return "auto_reset waits for a cycle without an overrun"
        return "auto_reset: the cause has cleared, the reset follows"

    def command(self, k: int) -> tuple[int, bool]:
        """Valve control word for cycle ``k`` and whether the spool setpoint is live (ACTIVE).

        In INIT/READY: DISABLED (with a one-cycle R-bit pulse after start-up and after a
        reset, to clear the valve's latched faults); while arming: HOLD; in FAULT: the
        configured safe command.
        """
        st = self.state
        if st == State.ACTIVE:
            return int(ControlWord.ACTIVE), True
        if st == State.FAULT:
            return int(self._safe_word), False
        if (st == State.INIT and not self.start_blocked
                and k - self.reset_cycle >= _REPULSE_CYCLES
                and self.valve_seen_cycle > self.reset_cycle + _PULSE_SETTLE
                and not self._valve_healthy(k)):
            # INIT, valve still (or again) latched, e.g. its watchdog tripped while the
            # loop stalled before closing it: claim it again (DISABLED either way)
            self._pulse_pending = True
        if self._pulse_pending and k > self.reset_cycle and k >= 1 and self._may_pulse():
            # R acts on its 0 -> 1 edge: one DISABLED cycle before, the pulse, DISABLED after
            self._pulse_pending = False
            self._operator_go = False
            self.reset_cycle = k
            return int(ControlWord.DISABLED_RESET), False
        if self.arm_left > 0:
            return int(ControlWord.HOLD), False
        return int(ControlWord.DISABLED), False
