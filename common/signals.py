"""Turn SIGINT and SIGTERM into a stop event, so that every process closes its Zenoh session cleanly.

The handler never sets the event itself. Python runs a signal handler in the main thread between two of
its bytecodes, and that thread may be inside ``event.wait()`` at that moment, holding the lock of the
event's condition (``Condition.wait`` takes it back before it returns): ``event.set()`` from the handler
would then wait for a lock its own thread holds, for ever. That is how a service now and then failed to
stop on SIGTERM and was killed after the supervisor's timeout (its main thread's stack ended in
``Event.set`` called from ``_handle`` called from ``Event.wait``). So the handler writes a byte to a pipe,
which takes no lock, and a thread of its own reads it and sets the event.
"""

from __future__ import annotations

import os
import signal
import threading
from types import FrameType


class StopSignal:
    """Sets ``event`` on SIGINT or SIGTERM (from the main thread); a second SIGINT raises KeyboardInterrupt."""

    def __init__(self, event: threading.Event | None = None):
        self.event = event or threading.Event()
        self.signum: int | None = None
        self._previous: dict[int, object] = {}
        self._pipe: tuple[int, int] | None = None
        self._relay: threading.Thread | None = None

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.event.is_set() and signum == signal.SIGINT:  # is_set reads a flag: no lock
            raise KeyboardInterrupt
        self.signum = signum
        try:
            os.write(self._pipe[1], b"\0")
        except OSError:  # the pipe is full (the relay is already waking) or closed (leaving): nothing lost
            pass

    def _run_relay(self, read_fd: int) -> None:
        while os.read(read_fd, 64):  # b"": the write end closed at the exit
            self.event.set()

    def __enter__(self) -> StopSignal:
        if threading.current_thread() is threading.main_thread():
            self._pipe = os.pipe()
            os.set_blocking(self._pipe[1], False)
            self._relay = threading.Thread(target=self._run_relay, args=(self._pipe[0],), name="stop-signal", daemon=True)
            self._relay.start()
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)  # type: ignore[arg-type]
        self._previous.clear()
        if self._pipe is not None:
            read_fd, write_fd = self._pipe
            os.close(write_fd)  # the relay reads the end and returns
            self._relay.join(1.0)
            os.close(read_fd)
            self._pipe = self._relay = None

    def wait(self, timeout_s: float | None = None) -> bool:
        return self.event.wait(timeout_s)

    def is_set(self) -> bool:
        return self.event.is_set()
