"""``python -m ehs_rt`` is ``ehs-rt``."""
from ehs_rt.cli import program

program()
