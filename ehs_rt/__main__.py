"""``python -m ehs_rt`` is ``ehs-rt``."""
import sys

from ehs_rt.cli import main

sys.exit(main())
