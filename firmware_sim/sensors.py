"""The LVDT and pressure nodes: sample the true plant with the sensor model, pack the frames.

One kernel call per sample (:func:`advance_and_sample`): it advances the hydraulics to the
sample instant, measures the position and the pressures P_A, P_B, P_S with the sensor
model of ``ehs-rt sim`` (:func:`ehs_rt.physics.sensor.measure_position`,
:func:`~ehs_rt.physics.sensor.measure_pressures`: noise, range, quantisation to the
``[sensors]`` LSBs), packs LVDT_Position and Pressure into the codecs' own buffers
(:func:`firmware_sim.frames.pack_frame`: the DBC's scaling, 10 nm per LVDT count, 0.5 kPa
per pressure count, which the default LSBs equal) and writes the trace row of the sample.
The paper's noise signal is computed in the kernel (a function of the sample time); the
white noise is drawn in Python before the call from the model's seeded streams
(:meth:`ehs_rt.physics.sensor.SensorParams.position_rng`, ``pressure_rng``), sample by
sample, so the nodes send what the offline loop measures for the same seed. The measured
values, after injected faults, stay in the nodes' shared ``io`` block (``y``, ``p_a``
...).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ehs_rt._jit import njit
from ehs_rt.can.codec import Codec
from ehs_rt.physics.noise import paper_noise_value
from ehs_rt.physics.params import P_PS, P_UMAX
from ehs_rt.physics.sensor import WhiteNoise, measure_position, measure_pressures, pack_sensor
from ehs_rt.physics.valve import XV
from firmware_sim.config import SensorConfig
from firmware_sim.faults import NodeFaults
from firmware_sim.frames import frame_table, pack_frame
from firmware_sim.hydraulics import K_DT, K_T0, Hydraulics, advance_hydraulics

_BLOCK = 4096  # white-noise samples drawn at a time (refilled in place; 3 per pressure sample)

# slots of the io block shared by the kernel and the nodes
IO_ZERO = 0  # always 0.0: frame signals the emulator does not set
IO_NOISE_Y, IO_NOISE_PA, IO_NOISE_PB, IO_NOISE_PS = 1, 2, 3, 4  # white noise of this sample
IO_RANGE = 5  # LVDT measuring range [m]
IO_COUNTER = 6  # Counter of the frames
IO_Y, IO_OOR, IO_SF = 7, 8, 9  # position [m], OutOfRange, SensorFault
IO_PA, IO_PB, IO_PS = 10, 11, 12  # chamber and supply pressures [Pa]
IO_NOISE_CASE = 13  # the paper's noise signal (1, 2) added in the kernel; 0: none
IO_ROW = 14  # trace row of this sample; -1: no trace
IO_N = 15

#: columns of the trace (one row per sample, true state before noise and quantisation)
TRACE_COLUMNS = ("t", "x1", "x2", "x3", "u", "spool_pct", "y", "counter")
TR_T, TR_X1, TR_X2, TR_X3, TR_U, TR_SPOOL, TR_Y, TR_COUNTER = range(8)

#: frames of the kernel (rows of its pack table) and where their signals come from
FRAME_LVDT, FRAME_PRESSURE = 0, 1
LVDT_SOURCES: Mapping[str, int] = {"Position": IO_Y, "SensorFault": IO_SF, "OutOfRange": IO_OOR}
PRESSURE_SOURCES: Mapping[str, int] = {"P_A": IO_PA, "P_B": IO_PB, "P_S": IO_PS}


@njit
def advance_and_sample(x: np.ndarray, spool: np.ndarray, cmd: np.ndarray, k: np.ndarray,
                       params: np.ndarray, valve: np.ndarray, dist: np.ndarray, io: np.ndarray,
                       sensor: np.ndarray, tab: np.ndarray, lvdt_buf: np.ndarray,
                       pressure_buf: np.ndarray, trace: np.ndarray) -> int:
    """Advance the hydraulics as ``k`` says (:func:`advance_hydraulics`), sample axis 0 into
    ``io`` with the packed sensor model ``sensor``, pack both frames and write the trace
    row ``io[IO_ROW]``. Returns the frames the kernel could not pack (bit 0
    LVDT_Position, bit 1 Pressure: a value outside its field), for the codec to pack."""
    advance_hydraulics(x, spool, cmd, k, params, valve, dist)
    t = k[K_T0] + k[K_DT] if k[K_DT] > 0.0 else k[K_T0]  # as the caller's plant.t
    case = int(io[IO_NOISE_CASE])
    noise = (paper_noise_value(case, t) if case != 0 else 0.0) + io[IO_NOISE_Y]
    y, oor = measure_position(x[0, 0], noise, sensor)  # clamped to the range (and flagged)
    io[IO_Y] = y
    io[IO_OOR] = 1.0 if oor else 0.0
    io[IO_SF] = 0.0
    io[IO_PA], io[IO_PB], io[IO_PS] = measure_pressures(
        x[0, 2], io[IO_NOISE_PA], io[IO_NOISE_PB], io[IO_NOISE_PS], params[0], sensor)
    counter = int(io[IO_COUNTER])
    row = int(io[IO_ROW])
    if row >= 0:
        r = trace[row]
        r[TR_T], r[TR_X1], r[TR_X2], r[TR_X3] = t, x[0, 0], x[0, 1], x[0, 2]
        r[TR_U], r[TR_Y], r[TR_COUNTER] = spool[0, XV], y, counter
        r[TR_SPOOL] = spool[0, XV] * 100.0 / params[0, P_UMAX]
    status = 0
    if not pack_frame(lvdt_buf, tab, FRAME_LVDT, io, counter):
        status |= 1
    if not pack_frame(pressure_buf, tab, FRAME_PRESSURE, io, counter):
        status |= 2
    return status


class _IoValue:
    """A node's measured value, read from the shared io block (``float`` or ``bool``)."""

    def __init__(self, slot: int, kind: type = float, doc: str = "") -> None:
        self.slot, self.kind, self.__doc__ = slot, kind, doc

    def __get__(self, node, owner=None):
        return self if node is None else self.kind(node.io[self.slot])


class _SensorNode:
    """A sensor node: its ``[sensors]`` configuration, injected faults, white-noise stream
    and the shared io block (slots ``IO_*``) its kernel fills."""

    def __init__(self, cfg: SensorConfig, faults: NodeFaults, rng: np.random.Generator,
                 io: np.ndarray) -> None:
        self.cfg = cfg
        self.faults = faults
        self._white = WhiteNoise(rng, _BLOCK)
        self.io = io


class LvdtNode(_SensorNode):
    """Position transducer: y = x1 + noise, clamped to the measuring range, quantised
    (freeze and sensorfault faults act on the sample)."""

    y = _IoValue(IO_Y, float, "Last measured position [m].")
    out_of_range = _IoValue(IO_OOR, bool, "The position was outside the measuring range.")
    sensor_fault = _IoValue(IO_SF, bool, "SensorFault set (injected fault).")

    def draw_noise(self) -> None:
        """This sample's white position noise into the io block (the paper's signal is
        computed in the kernel)."""
        sigma = self.cfg.position_noise_m
        if sigma > 0.0:
            self.io[IO_NOISE_Y] = sigma * self._white.next()

    def apply_faults(self, t: float) -> None:
        """Injected value faults and sensorfault on the sample at ``t`` [s] (fault path only)."""
        io = self.io
        (io[IO_Y],) = self.faults.values(t, (float(io[IO_Y]),))
        io[IO_SF] = 1.0 if self.faults.active("sensorfault", t) is not None else 0.0


class PressureNode(_SensorNode):
    """Chamber pressures P_A, P_B from the load pressure (symmetric cylinder) and P_S."""

    p_a = _IoValue(IO_PA, float, "Last measured chamber pressure A [Pa].")
    p_b = _IoValue(IO_PB, float, "Last measured chamber pressure B [Pa].")
    p_s = _IoValue(IO_PS, float, "Last measured supply pressure [Pa].")

    def draw_noise(self) -> None:
        """White noise of P_A, P_B, P_S into the io block (nothing when sigma is 0)."""
        sigma = self.cfg.pressure_noise_pa
        if sigma > 0.0:
            io, w = self.io, self._white
            io[IO_NOISE_PA] = sigma * w.next()
            io[IO_NOISE_PB] = sigma * w.next()
            io[IO_NOISE_PS] = sigma * w.next()

    def apply_faults(self, t: float) -> None:
        """Injected value faults on the sample at ``t`` [s] (fault path only)."""
        io = self.io
        io[IO_PA], io[IO_PB], io[IO_PS] = self.faults.values(
            t, (float(io[IO_PA]), float(io[IO_PB]), float(io[IO_PS])))


class Sensors:
    """The LVDT and pressure nodes, sampled and packed by one kernel call per sample.

    :param hydraulics: the axis they measure (advanced by :meth:`sample`).
    :param lvdt, pressure: the codecs whose ``data`` buffers receive the frames.
    """

    def __init__(self, cfg: SensorConfig, lvdt_faults: NodeFaults, pressure_faults: NodeFaults,
                 hydraulics: Hydraulics, lvdt: Codec, pressure: Codec,
                 trace: np.ndarray | None = None) -> None:
        self.io = np.zeros(IO_N)
        self.io[IO_RANGE] = cfg.lvdt_range_m
        self.io[IO_PS] = hydraulics.plant.params[0, P_PS]
        self.io[IO_NOISE_CASE] = cfg.noise_case if cfg.paper_noise else 0
        self.sensor = pack_sensor(cfg)
        #: the trace rows :meth:`sample` writes (n, len(TRACE_COLUMNS))
        self.trace = trace if trace is not None else np.zeros((1, len(TRACE_COLUMNS)))
        self.lvdt = LvdtNode(cfg, lvdt_faults, cfg.position_rng(), self.io)
        self.pressure = PressureNode(cfg, pressure_faults, cfg.pressure_rng(), self.io)
        self.hydraulics = hydraulics
        self.codecs = (lvdt, pressure)
        sources = (LVDT_SOURCES, PRESSURE_SOURCES)
        self.table = frame_table(self.codecs, sources, IO_ZERO)
        # codec path (faults, or a value outside its field): (codec index, io slot, int?)
        self._to_codec = tuple(
            tuple((c.index(name), slot, c.signals[c.index(name)].integer)
                  for name, slot in src.items())
            for c, src in zip(self.codecs, sources))
        buffers = tuple(np.frombuffer(c.data, dtype=np.uint8) for c in self.codecs)
        self._args = (*hydraulics.kernel_args(), self.io, self.sensor, self.table, *buffers,
                      self.trace)
        self._plant = hydraulics.plant

    def sample(self, dt: float, counter: int, row: int = -1) -> int:
        """Advance the hydraulics by ``dt`` [s] (none if <= 0), sample at the new ``t``,
        pack both frames with ``counter`` and write trace row ``row`` (-1: none). Returns
        the frames the codec must pack (bit 0 LVDT_Position, bit 1 Pressure); injected
        freeze/sensorfault are applied here."""
        plant = self._plant
        t = plant.t + dt if dt > 0.0 else plant.t
        io = self.io
        self.lvdt.draw_noise()
        self.pressure.draw_noise()
        io[IO_COUNTER] = counter
        io[IO_ROW] = row
        self.hydraulics.set_step(dt)
        status = advance_and_sample(*self._args)
        plant.t = t
        if self.lvdt.faults.any:
            self.lvdt.apply_faults(t)
            if row >= 0:
                self.trace[row, TR_Y] = io[IO_Y]
        if self.pressure.faults.any:
            self.pressure.apply_faults(t)
        return status

    def retrace_spool(self, row: int) -> None:
        """Rewrite u and the spool position of trace row ``row`` (after the valve moved the
        spool between the sample and the end of the SYNC: a fault, in the ideal model)."""
        r, state = self.trace[row], self.hydraulics
        r[TR_U], r[TR_SPOOL] = state.u[0], state.spool_pct

    def to_codec(self, frame: int) -> Codec:
        """Copy frame ``frame``'s measured values into its codec's ``values`` (for packing
        by the codec: the fault path); returns the codec."""
        codec, io = self.codecs[frame], self.io
        v = codec.values
        for i, slot, integer in self._to_codec[frame]:
            v[i] = int(io[slot]) if integer else float(io[slot])
        return codec
