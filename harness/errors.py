"""Errors a user can cause, as opposed to bugs."""


class UserError(Exception):
    """Bad input from the user: the CLI prints its message on one line and exits 2."""


class PluginError(UserError):
    """A plugin could not be found, loaded or is registered twice."""


class HardwareError(RuntimeError):
    """A fault of a real arm's hardware (a stalled box, a tripped watchdog or pose gate, a
    lost tracker), raised after the arm was vented: a case fails on it; a command that
    drives the arm outside a case (collect, train, calibrate) stops with one line, exit 1."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so that every ``finally`` runs (robots are vented); the
    CLI exits 143 on it, 130 on Ctrl-C."""
