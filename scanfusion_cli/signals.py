"""How a long run is stopped: SIGINT, SIGTERM and SIGHUP.

:class:`StopRequest` is the one rule of `fuse`, `extract` and `simulate`: the first signal sets
:attr:`StopRequest.signum` (the run stops at its next step and completes its output), a second
raises KeyboardInterrupt (the output is abandoned). It is installed in the main thread only, and
never over a signal that is ignored (a worker process of `sweep` ignores SIGINT: the parent
handles it; `nohup` ignores SIGHUP).
"""

from __future__ import annotations

import signal
import threading
from typing import Any

#: Signals that end a run early with a complete output (the first; a second abandons it).
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class StopRequest:
    """The stop rule of the module docstring, as a context manager (``enabled=False``: the
    signals are left alone)."""

    def __init__(self, enabled: bool = True) -> None:
        self.enabled = enabled
        self.signum: int | None = None
        self._old: dict[int, Any] = {}

    def _handler(self, signum: int, frame: object) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum

    def __enter__(self) -> StopRequest:
        if self.enabled and threading.current_thread() is threading.main_thread():
            for sig in STOP_SIGNALS:
                try:
                    old = signal.getsignal(sig)
                    if old is signal.SIG_IGN or old is None:
                        continue
                    signal.signal(sig, self._handler)
                    self._old[sig] = old
                except (ValueError, OSError):  # pragma: no cover - not the main interpreter
                    pass
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old.clear()
