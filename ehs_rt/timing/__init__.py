"""Timing, the leaf both sides of the bus stand on: the loop clock and its sleeps
(:mod:`.clock`), the opt-in real-time settings of a thread (:mod:`.rt`) and fixed-bin
latency histograms (:mod:`.histogram`). It imports nothing of ehs-rt but its configuration
fields; the controller's runtime, the plant emulator and the benches use it alike."""
