"""ehs-rt: real-time command-filter-based velocity-free tracking control of an
electrohydraulic servo axis over CAN (Zhao et al., Mathematics 13(19) 3081, 2025).

Layers (dependencies point down only):
``physics`` (plant model) <- ``control`` (observers, filters, controllers) <- ``sim``;
``can`` (DBC, codecs, E2E, bus) is independent of control; ``runtime`` wires both;
``cli`` holds the thin commands.
"""

__version__ = "0.1.0"
