"""The command-line flags shared by ``ehs-rt`` and ``ehs-plant`` (the CAN bus, the
real-time settings) and the one function per group that turns the parsed flags into the
library's options (:class:`ehs_rt.can.BusOptions`, :class:`ehs_rt.timing.rt.RtOptions`).
Command-line code only: no library module imports argparse (an import-linter contract)."""

from __future__ import annotations

import argparse
import os

from ehs_rt.can.bus import DEFAULT_BITRATE, BusOptions
from ehs_rt.timing.rt import RtError, RtOptions

__all__ = ["add_bus_arguments", "add_rt_arguments", "bus_options", "positive_int",
           "rt_options"]


def positive_int(text: str) -> int:
    """argparse type: an integer > 0 (decimal, or 0x.. hex)."""
    try:
        value = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} is out of range; valid: > 0")
    return value


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``-i/--interface``, ``-c/--channel``, ``-b/--bitrate``, ``--rx-buffer``."""
    g = parser.add_argument_group(
        "CAN bus", "Without -i/-c, python-can's configuration is used (CAN_INTERFACE, "
        "CAN_CHANNEL, CAN_BITRATE or ~/.canrc). Examples: -i socketcan -c vcan0; "
        "-i virtual -c lab")
    g.add_argument("-i", "--interface", metavar="NAME",
                   help="python-can interface: socketcan, virtual, pcan, kvaser, ...")
    g.add_argument("-c", "--channel", metavar="CHANNEL",
                   help="channel of the interface, e.g. vcan0, can0 (socketcan) or any name "
                        "(virtual)")
    g.add_argument("-b", "--bitrate", metavar="BPS", type=positive_int,
                   help=f"bus bit rate in bit/s for the bus-load check and for interfaces "
                        f"that set it (default {DEFAULT_BITRATE}; socketcan's is set with "
                        f"'ip link')")
    g.add_argument("--rx-buffer", metavar="BYTES", type=positive_int,
                   help="kernel receive buffer (SO_RCVBUF) on socketcan, e.g. 262144")


def bus_options(args: argparse.Namespace) -> BusOptions:
    """The bus flags of :func:`add_bus_arguments` (absent ones: python-can's config)."""
    return BusOptions(interface=getattr(args, "interface", None),
                      channel=getattr(args, "channel", None),
                      bitrate=getattr(args, "bitrate", None),
                      rx_buffer=getattr(args, "rx_buffer", None))


def add_rt_arguments(parser: argparse.ArgumentParser) -> None:
    """The RT flags shared by ``ehs-rt run``, ``demo`` and ``bench jitter``."""
    g = parser.add_argument_group("real-time options (docs/realtime.md)")
    g.add_argument("--rt-priority", type=int, metavar="N", default=None,
                   help="SCHED_FIFO priority 1..99 for the loop thread (needs CAP_SYS_NICE)")
    g.add_argument("--cpu", type=int, metavar="N", default=None,
                   help="pin the loop thread to CPU N")
    g.add_argument("--mlock", action="store_true",
                   help="mlockall(MCL_CURRENT|MCL_FUTURE) (needs CAP_IPC_LOCK or memlock limit)")
    g.add_argument("--rt-best-effort", action="store_true",
                   help="skip RT settings that lack their privilege with a warning "
                        "instead of exiting")
    g.add_argument("--timer-slack-ns", type=int, metavar="NS", default=1,
                   help="timer slack of the loop thread (default 1 ns; kernel default 50000)")


def rt_options(args: argparse.Namespace) -> RtOptions:
    """RtOptions from :func:`add_rt_arguments`'s flags (RtError names a bad value, and a
    ``--cpu`` this process may not run on, before anything starts)."""
    try:
        opts = RtOptions(priority=args.rt_priority, cpu=args.cpu, mlock=args.mlock,
                         best_effort=args.rt_best_effort, timer_slack_ns=args.timer_slack_ns)
    except RtError as exc:  # "[rt] priority = 0 is out of range; ..." -> the flag's name
        msg = str(exc).replace("[rt] priority =", "--rt-priority").replace(
            "[rt] cpu =", "--cpu").replace("[rt] timer_slack_ns =", "--timer-slack-ns")
        raise RtError(msg) from None
    if opts.cpu is not None and not opts.best_effort:
        allowed = sorted(os.sched_getaffinity(0))
        if opts.cpu not in allowed:
            raise RtError(f"--cpu {opts.cpu} is not available to this process; valid: "
                          f"{', '.join(map(str, allowed))}; or pass --rt-best-effort")
    return opts
