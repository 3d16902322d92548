"""One axis's configuration tables, shared by every program that reads an axis file.

- :mod:`ehs_rt.axis.plant`: the rig without the controller's gains (``[plant]``,
  ``[valve]``, ``[model]``, ``[disturbance]``, ``[trajectory]``): physics, valve and
  reference only, so the plant emulator reads its true plant without importing control;
- :mod:`ehs_rt.axis.config`: :class:`~ehs_rt.axis.config.AxisConfig`, those tables plus
  ``[controller]`` (the gains), for ``ehs-rt sim``, the daemon, ``ehs-rt demo`` and the
  commissioning commands.

This file imports nothing, so importing :mod:`ehs_rt.axis.plant` does not load control.
"""
