"""Opening the CAN bus: one function for every node and tool.

``-i/--interface``, ``-c/--channel`` and ``-b/--bitrate`` win; whatever they leave open comes
from python-can's own configuration (``CAN_INTERFACE``, ``CAN_CHANNEL``, ``CAN_BITRATE``
environment variables, ``~/.canrc``, ``~/.can``, ``/etc/can.conf``). The ids a node consumes
become receive filters: on ``socketcan`` python-can installs them in the kernel
(``CAN_RAW_FILTER``), so the process is never woken for frames it does not read; other
interfaces filter in python-can. Failures (no interface configured, unknown interface,
no SocketCAN in the kernel, no such device, device down, permission) become one
:class:`BusOpenError` line that says what to do.

Example (the command-line flags: :mod:`ehs_rt.flags`)::

    bus = BusOptions(interface="virtual", channel="lab").open(receive_ids=[0x190, 0x191])
"""

from __future__ import annotations

import errno
import logging
import socket
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from ehs_rt.config import ConfigError

log = logging.getLogger(__name__)

#: bit rate assumed when neither -b nor python-can's configuration gives one (bit/s)
DEFAULT_BITRATE = 1_000_000
_SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)
_IFF_UP = 0x1


class BusOpenError(ConfigError):
    """The CAN bus could not be opened; the message says why and what to do."""


@dataclass(frozen=True)
class BusOptions:
    """Which bus to open: each None is left to python-can's configuration.

    :param interface: python-can interface name (socketcan, virtual, pcan, ...).
    :param channel: the interface's channel (vcan0, can0, any name on virtual).
    :param bitrate: bit/s, for the bus-load check and interfaces that set it.
    :param rx_buffer: socket receive buffer in bytes (socketcan; ignored elsewhere).
    """

    interface: str | None = None
    channel: str | None = None
    bitrate: int | None = None
    rx_buffer: int | None = None

    def open(self, receive_ids: Iterable[int] | None = None, **kwargs: Any) -> can.BusABC:
        """:func:`open_bus` with these options."""
        return open_bus(interface=self.interface, channel=self.channel, bitrate=self.bitrate,
                        receive_ids=receive_ids, rx_buffer=self.rx_buffer, **kwargs)

    def resolved(self) -> dict[str, Any]:
        """:func:`resolve_config` of these options (interface, channel, ...)."""
        return resolve_config(self.interface, self.channel, self.bitrate)

    @property
    def effective_bitrate(self) -> int:
        """:func:`effective_bitrate` of these options."""
        return effective_bitrate(self.bitrate)


def resolve_config(interface: str | None = None, channel: str | None = None,
                   bitrate: int | None = None) -> dict[str, Any]:
    """The python-can configuration the given values leave, merged with python-can's own
    sources (environment, ``~/.canrc``). Keys: at least ``interface``, ``channel``."""
    given: dict[str, Any] = {}
    if interface is not None:
        given["interface"] = interface
    if channel is not None:
        given["channel"] = channel
    if bitrate is not None:
        given["bitrate"] = bitrate
    try:
        cfg = can.util.load_config(config=given)
    except can.CanInterfaceNotImplementedError as exc:
        if "Unknown interface type \"None\"" not in str(exc):
            raise BusOpenError(_unknown_interface(given.get("interface"), exc)) from None
        cfg = {}  # type: ignore[assignment]  # nothing configured: said below
    except (ValueError, TypeError) as exc:
        raise BusOpenError(f"invalid python-can configuration: {exc}") from None
    if cfg.get("interface") is None:
        raise BusOpenError("no CAN interface given: use -i/--interface and -c/--channel "
                           "(e.g. -i socketcan -c vcan0, or -i virtual -c lab), or set "
                           "CAN_INTERFACE and CAN_CHANNEL, or configure ~/.canrc")
    return cfg


def effective_bitrate(bitrate: int | None = None) -> int:
    """Bit rate for the bus-load check [bit/s]: ``bitrate`` (-b), else python-can's
    configured bitrate, else :data:`DEFAULT_BITRATE`."""
    b = bitrate
    if b:
        return int(b)
    try:
        cfg = can.util.load_config(config={"interface": "virtual"})
        return int(cfg.get("bitrate") or DEFAULT_BITRATE)
    except Exception:  # a broken ~/.canrc must not hide the real error later
        return DEFAULT_BITRATE


def _unknown_interface(interface: str | None, exc: Exception) -> str:
    valid = ", ".join(sorted(can.VALID_INTERFACES))
    return f"unknown CAN interface {interface!r} ({exc}); valid: {valid}"


def _sysfs_flags(channel: str) -> int | None:
    try:
        return int(Path("/sys/class/net", channel, "flags").read_text().strip(), 16)
    except (OSError, ValueError):
        return None


def _explain_os_error(exc: OSError, interface: str, channel: str | None) -> str:
    where = f"{interface}:{channel}" if channel else interface
    code = exc.errno
    if code == errno.EAFNOSUPPORT:
        return (f"cannot open {where}: this kernel has no SocketCAN (AF_CAN) support; use "
                "-i virtual here, or a Linux with the can/vcan modules (tools/test runs the "
                "vcan suite in a micro-VM)")
    if code == errno.ENODEV:
        return (f"cannot open {where}: no such CAN interface {channel!r} (create it: sudo ip "
                f"link add dev {channel} type vcan && sudo ip link set {channel} up)")
    if code == errno.ENETDOWN:
        return f"cannot open {where}: CAN interface {channel!r} is down (sudo ip link set " \
               f"{channel} up)"
    if code in (errno.EPERM, errno.EACCES):
        return f"cannot open {where}: permission denied ({exc.strerror})"
    return f"cannot open {where}: {exc.strerror or exc}"


def _check_socketcan(channel: str) -> None:
    """Fail early, with the reason, where python-can would fail late or obscurely: no
    AF_CAN in the kernel, no such device, device down (binding to a down device works;
    only the first send would fail)."""
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError as exc:
        raise BusOpenError(_explain_os_error(exc, "socketcan", channel)) from None
    flags = _sysfs_flags(channel)
    if flags is None and Path("/sys/class/net").is_dir():
        raise BusOpenError(_explain_os_error(OSError(errno.ENODEV, "No such device"),
                                             "socketcan", channel))
    if flags is not None and not flags & _IFF_UP:
        raise BusOpenError(_explain_os_error(OSError(errno.ENETDOWN, "Network is down"),
                                             "socketcan", channel))


def open_bus(interface: str | None = None, channel: str | None = None,
             bitrate: int | None = None, receive_ids: Iterable[int] | None = None,
             rx_buffer: int | None = None, **kwargs: Any) -> can.BusABC:
    """Open a python-can bus.

    :param interface: python-can interface name; ``None`` -> python-can's configuration.
    :param channel: interface channel; ``None`` -> python-can's configuration.
    :param bitrate: bit/s, passed to interfaces that set it (socketcan's is set with ip).
    :param receive_ids: 11-bit ids this node consumes (exact-match filters, kernel filters
        on socketcan); ``None`` receives everything.
    :param rx_buffer: socket receive buffer in bytes (socketcan; ignored elsewhere).
    :param kwargs: passed to ``can.Bus`` (e.g. ``receive_own_messages=True``).
    :raises BusOpenError: with one line saying what failed and what to do.
    """
    cfg = resolve_config(interface, channel, bitrate)
    iface = str(cfg["interface"])
    chan = cfg.get("channel")
    if receive_ids is not None:
        ids = sorted(set(int(i) for i in receive_ids))
        bad = [i for i in ids if not 0 <= i <= 0x7FF]
        if bad:
            raise BusOpenError(f"receive id 0x{bad[0]:X} is not an 11-bit id (0..0x7FF)")
        cfg["can_filters"] = [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids]
    cfg.update(kwargs)
    if iface == "socketcan" and chan:
        _check_socketcan(str(chan))
    try:
        bus = can.Bus(ignore_config=True, **cfg)
    except can.CanInterfaceNotImplementedError as exc:
        raise BusOpenError(_unknown_interface(iface, exc)) from None
    except OSError as exc:
        raise BusOpenError(_explain_os_error(exc, iface, chan)) from None
    except can.CanInitializationError as exc:
        cause = exc.__cause__ or exc.__context__
        if isinstance(cause, OSError):
            raise BusOpenError(_explain_os_error(cause, iface, chan)) from None
        raise BusOpenError(f"cannot open {iface}:{chan}: {exc}") from None
    except (ValueError, TypeError, ImportError) as exc:
        raise BusOpenError(f"cannot open {iface}:{chan}: {exc}") from None
    if rx_buffer is not None:
        _set_rx_buffer(bus, iface, rx_buffer)
    log.debug("opened %s:%s filters=%s", iface, chan, cfg.get("can_filters"))
    return bus


def _set_rx_buffer(bus: can.BusABC, interface: str, size: int) -> int | None:
    """Set SO_RCVBUF (SO_RCVBUFFORCE first, which needs CAP_NET_ADMIN); returns the size
    the kernel reports (it doubles the request for bookkeeping), or None if unsupported."""
    sock = getattr(bus, "socket", None)
    if not isinstance(sock, socket.socket):
        log.info("--rx-buffer is ignored on interface %r (only socketcan has a socket "
                 "receive buffer)", interface)
        return None
    try:
        sock.setsockopt(socket.SOL_SOCKET, _SO_RCVBUFFORCE, size)
    except OSError:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)
    got = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    if got < size:
        log.warning("receive buffer is %d bytes, less than the %d requested (the kernel caps "
                    "SO_RCVBUF at net.core.rmem_max without CAP_NET_ADMIN)", got, size)
    return got
