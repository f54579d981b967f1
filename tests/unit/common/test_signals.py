"""SIGINT and SIGTERM become the stop event, also when the signal comes while the main thread is inside
the event's own wait (which holds the event's lock for a moment): setting the event from the handler
there deadlocked a service now and then, and the supervisor killed it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import pytest

from common.signals import StopSignal

ROOT = Path(__file__).resolve().parents[3]


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=ROOT, capture_output=True, text=True,
                          timeout=20)  # fmt: skip


def test_a_signal_while_the_main_thread_holds_the_events_lock_still_stops_it():
    # The handler runs in the main thread at the next bytecode after os.kill, while it holds the lock
    # that Event.set takes: a handler that set the event itself would wait for that lock for ever.
    done = _run("""
        import os, signal, sys
        from common.signals import StopSignal
        with StopSignal() as stop:
            with stop.event._cond:
                os.kill(os.getpid(), signal.SIGTERM)
                for _ in range(1000):
                    pass
            print("stopped" if stop.wait(5.0) else "not stopped", stop.signum == signal.SIGTERM)
    """)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["stopped", "True"]


def test_sigint_then_a_second_sigint_raises_keyboard_interrupt():
    done = _run("""
        import os, signal
        from common.signals import StopSignal
        with StopSignal() as stop:
            os.kill(os.getpid(), signal.SIGINT)
            assert stop.wait(5.0), "the first SIGINT stops"
            try:
                os.kill(os.getpid(), signal.SIGINT)
                for _ in range(100000):
                    pass
            except KeyboardInterrupt:
                print("interrupted")
    """)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "interrupted"


def test_the_handlers_and_the_relay_are_gone_after_the_block():
    before = signal.getsignal(signal.SIGTERM)
    with StopSignal() as stop:
        assert signal.getsignal(signal.SIGTERM) == stop._handle
        relay = stop._relay
        assert relay.is_alive()
    assert signal.getsignal(signal.SIGTERM) == before
    relay.join(2.0)
    assert not relay.is_alive() and not stop.is_set()


@pytest.mark.skipif(os.name != "posix", reason="signals")
def test_outside_the_main_thread_it_installs_nothing_and_is_a_plain_event():
    seen = {}

    def body():
        with StopSignal() as stop:
            seen["handler"] = signal.getsignal(signal.SIGTERM)
            stop.event.set()
            seen["set"] = stop.wait(0.1)

    before = signal.getsignal(signal.SIGTERM)
    t = threading.Thread(target=body)
    t.start()
    t.join(5.0)
    assert seen == {"handler": before, "set": True}
