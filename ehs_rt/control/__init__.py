"""Control core: gain schedule (eq. 12), cascaded AESO / LESO (eq. 11, 13-15), command
filters (eq. 21), filtering-error compensation (eq. 24, 28, 32), virtual controls and the
valve command (eq. 26, 30, 34), the spool step for a real valve, and the four named
controllers.

Pure: no I/O, no clock, no CAN. ``t`` advances by the sample period inside ``step``.
"""

from ehs_rt.control.controller import CONTROLLERS, Controller, ControllerSpec, make_controller
from ehs_rt.control.gains import ControllerGains, design_gains, paper_gains

__all__ = ["CONTROLLERS", "Controller", "ControllerSpec", "ControllerGains", "design_gains",
           "make_controller", "paper_gains"]
