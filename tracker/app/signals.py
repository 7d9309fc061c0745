"""The daemon's stop signals: SIGINT, SIGTERM and SIGHUP each ask for a clean stop.

`tracker run` installs :class:`StopSignals` before anything else (before the config is
read, the drivers load and the Zenoh session opens), so a signal during start-up is
noted too: start-up ends its current step, the daemon logs the signal and its final
status and exits 0. SIGHUP stops like SIGTERM (the log has no file to reopen: it goes to
stderr, and journald or the supervisor owns the file). Later signals while stopping
are noted and change nothing: the stop already takes less than a second.
"""

from __future__ import annotations

import signal

#: Each of these asks for a clean stop.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class StopSignals:
    """Notes the stop signals; the daemon's loops poll :meth:`first_name`."""

    def __init__(self) -> None:
        #: Names of the stop signals received, in order of arrival.
        self.received: list[str] = []

    def install(self) -> StopSignals:
        """Handle every stop signal from now on (call from the main thread)."""
        for sig in STOP_SIGNALS:
            signal.signal(sig, self._on_signal)
        return self

    def _on_signal(self, signum: int, _frame: object) -> None:
        # A list append and nothing else: the handler runs between two bytecodes of the
        # main thread, which may hold any lock at that moment (an Event's, the log
        # queue's), and taking one of those here would deadlock.
        self.received.append(signal.Signals(signum).name)

    def first_name(self) -> str | None:
        """The first stop signal received (its name: a reason to stop), or None: what
        the daemon polls as its ``should_stop``."""
        return self.received[0] if self.received else None
