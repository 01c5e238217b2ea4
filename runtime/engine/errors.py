"""Exceptions the library raises for the command line to map onto its exit status.

- ``ConfigError``: a configuration file that cannot be used (exit 2);
- ``SettingError``: the user's input or setting cannot be used (exit 2): one line naming
  what is wrong and the fix;
- ``EnvironmentFailure``: the machine failed (disk full, compiler crashed, scheduler
  unreachable, an artifact that changed under us): exit 4.
"""

from __future__ import annotations

import threading

#: Set by the command line's SIGINT, SIGTERM and SIGHUP handlers.  The handlers also raise at once,
#: but an exception raised while a finalizer runs is swallowed by Python, and one raised inside a
#: C library's callback (CasADi's, IPOPT's) is turned into a solver status, so long waits (the
#: pool's) and every solver call look at this too.  ``interrupt_signal`` holds the signal's number.
interrupted = threading.Event()
interrupt_signal: list[int] = []


class ConfigError(ValueError):
    """A user error in a configuration file (one line naming the key and the allowed range): exit 2."""


class BadRequest(ValueError):
    """A request that makes no sense for this configuration (a branch without balls, 0 rpm with balls ...):
    a user error, exit 2."""


class SettingError(ValueError):
    """A user's setting (a cache directory, a scheduler address...) that cannot be used: exit 2."""


class EnvironmentFailure(RuntimeError):
    """A failure of the environment rather than of the input: exit 4."""


class NumericalError(RuntimeError):
    """A solve or an integration that did not converge (exit 3).  The keyword ``facts`` (the last
    residual, the time reached ...) become attributes, for the one line that reports it."""

    def __init__(self, message: str, **facts):
        super().__init__(message)
        self.__dict__.update(facts)


class IntegrationError(NumericalError):
    """A time integration failed; ``t_reached`` (s) says where."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so that pools are cancelled and nothing is left half-written."""


class HungUp(Terminated):
    """SIGHUP (the terminal went away): handled as SIGTERM, exit status 129."""


def interrupt_for(signum: int) -> KeyboardInterrupt:
    """The exception a stop signal is raised as: Terminated (SIGTERM), HungUp (SIGHUP), else KeyboardInterrupt."""
    import signal

    if signum == signal.SIGTERM:
        return Terminated()
    if signum == getattr(signal, "SIGHUP", None):
        return HungUp()
    return KeyboardInterrupt()


def raise_if_interrupted() -> None:
    """Raise KeyboardInterrupt (Terminated for SIGTERM, HungUp for SIGHUP) if a handler flagged an interrupt."""
    if interrupted.is_set():
        raise interrupt_for(interrupt_signal[-1] if interrupt_signal else 2)


def stop_signals() -> tuple:
    """The signals the command line stops on: SIGINT, SIGTERM and (where it exists) SIGHUP."""
    import signal

    return tuple(s for s in (signal.SIGINT, signal.SIGTERM, getattr(signal, "SIGHUP", None)) if s is not None)


class deferred_interrupts:
    """``with deferred_interrupts():`` around a call into a C library that calls back into Python
    (IPOPT through ``casadi.nlpsol``): inside, a stop signal only flags ``interrupted`` (an
    exception raised in a callback would be swallowed by the library, or turned into a warning
    and a solver status); the callbacks look at the flag and stop the solve, and on leaving the
    block the interrupt is raised.  A no-op outside the main thread or where no handler of ours
    is installed (a library call without the command line keeps Python's default behaviour)."""

    def __enter__(self):
        import signal

        self._old = {}
        if threading.current_thread() is not threading.main_thread():
            return self

        def flag(signum, frame):
            interrupt_signal.append(signum)
            interrupted.set()

        for sig in stop_signals():
            old = signal.getsignal(sig)
            if getattr(old, "_autobal_stop", False):  # ours: the command line's handler
                self._old[sig] = signal.signal(sig, flag)
        return self

    def __exit__(self, exc_type, exc, tb):
        import signal

        for sig, old in self._old.items():
            signal.signal(sig, old)
        if exc_type is None or not issubclass(exc_type, KeyboardInterrupt):
            raise_if_interrupted()  # an interrupt wins over a solver's error caused by it
        return False
