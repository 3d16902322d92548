"""The optional parts of the install (``pyproject.toml``'s extras) and the one-line
message a command gives when it needs one that is not installed.

The core install runs the controller daemon (``ehs-rt run``), the emulator
(``ehs-plant``), ``ehs-rt sim`` / ``demo`` / ``busload`` / ``bench``; figures need the
``plot`` extra (matplotlib), ``identify`` and ``tune`` the ``commission`` extra (scipy,
Optuna)."""

from __future__ import annotations

import importlib.util

from ehs_rt.config import ConfigError

__all__ = ["EXTRAS", "MissingExtra", "extra_of", "require"]

#: extra -> the top-level modules it installs
EXTRAS: dict[str, tuple[str, ...]] = {
    "plot": ("matplotlib",),
    "commission": ("scipy", "optuna"),
}


class MissingExtra(ConfigError):
    """A command needs an extra that is not installed (exit 2, one line)."""


def extra_of(module: str) -> str | None:
    """The extra that installs ``module`` (a dotted name), or None."""
    root = module.split(".")[0]
    return next((extra for extra, mods in EXTRAS.items() if root in mods), None)


def message(what: str, module: str, extra: str) -> str:
    return (f"{what} needs {module}, which is not installed (it comes with the "
            f"'{extra}' extra): pip install 'ehs-rt[{extra}]'")


def require(extra: str, what: str) -> None:
    """Raise :class:`MissingExtra` naming ``extra`` unless all its modules are installed
    (``what``: the command or flag that needs it, e.g. ``"ehs-rt tune"``)."""
    for module in EXTRAS[extra]:
        try:
            found = importlib.util.find_spec(module) is not None
        except ModuleNotFoundError:
            found = False
        if not found:
            raise MissingExtra(message(what, module, extra))
