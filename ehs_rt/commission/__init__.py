"""Commissioning a rig: the excitation experiment and the model fit (``ehs-rt identify``),
and the robust gain search over an uncertainty set (``ehs-rt tune``).

- :mod:`~ehs_rt.commission.excitation`: the ``[identify]`` table, the excitation signal
  (chirp, PRBS) and the experiment's controller (a conservative PID plus the signal);
- :mod:`~ehs_rt.commission.experiment`: that controller through the real control loop,
  against a bus or the in-process emulator, recorded;
- :mod:`~ehs_rt.commission.recording`: the columns of a recording the fit may use;
- :mod:`~ehs_rt.commission.fitmodel`, :mod:`~ehs_rt.commission.fit`: the model of what
  crossed the bus and its least-squares fit (equation error, then output error);
- :mod:`~ehs_rt.commission.axisfile`: writing a complete axis TOML file;
- :mod:`~ehs_rt.commission.uncertainty`: the ``[tune]`` and ``[model_ranges]`` tables,
  the uncertainty set and its corners;
- :mod:`~ehs_rt.commission.objective`: a candidate's figures on the uncertainty set
  (:mod:`ehs_rt.sim.batch`), its score and smoothness, the structured first trials;
- :mod:`~ehs_rt.commission.search`: one process's side of the study (ask and tell in
  batches, TPE, the local refinement, the worker processes);
- :mod:`~ehs_rt.commission.study`: the study's storage (SQLite, journal, RDB) and the
  thread that writes to it;
- :mod:`~ehs_rt.commission.tune`: a whole run (the workers, Ctrl-C, the outcome), the
  progress line and the comparison table.
"""

#: the tables of the commissioning commands (``[identify]``, ``[tune]``, and
#: ``[model_ranges]``, which identify writes and tune reads), registered in pyproject.toml
#: so that their output files serve every program as they are
COMMISSION_TABLES = ("identify", "model_ranges", "tune")
