"""The in-process rig: the controller's real loop closed on a partner in the same process,
for ``ehs-rt demo``, the commissioning experiment, the benchmarks and the tests.

- :mod:`ehs_rt.harness.loopback`: the loop and the plant emulator (:mod:`firmware_sim`)
  on python-can's ``virtual`` bus (:func:`~ehs_rt.harness.loopback.run_loopback`), the
  emulator in its own thread or driven in the loop's
  (:class:`~ehs_rt.harness.loopback.SynchronousEmulatorBus`);
- :mod:`ehs_rt.harness.responder`: scripted sensor and valve nodes without physics
  (:class:`~ehs_rt.harness.responder.ScriptedNodes`,
  :class:`~ehs_rt.harness.responder.ScriptedRig`).

The harness may depend on both sides of the bus (the runtime and the emulator); neither
side imports it.
"""
