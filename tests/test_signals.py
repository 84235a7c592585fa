"""errors.handling_signals, the one installer of signal handlers, and StopOnSigterm built on it."""

import os
import signal
import threading
import time

import pytest

from hopperlab import errors
from hopperlab.errors import StopOnSigterm, Terminated, handling_signals, ignore_between_runs


def _deliver(sig, until, timeout=5.0):
    """Send ``sig`` to this process and wait until ``until()`` holds (signals land between bytecodes)."""
    os.kill(os.getpid(), sig)
    deadline = time.monotonic() + timeout
    while not until() and time.monotonic() < deadline:
        time.sleep(0.01)


@pytest.fixture
def sigint_restored(monkeypatch):
    """SIGINT's handler and the record of signals ignored between runs put back after the test."""
    monkeypatch.setattr(errors, "_IGNORED_BETWEEN_RUNS", set())
    previous = signal.getsignal(signal.SIGINT)
    yield
    signal.signal(signal.SIGINT, previous)


@pytest.fixture
def sigint_ignored(sigint_restored):
    """Ctrl-C ignored as in a process started so (a shell's background job)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def test_handlers_run_and_the_previous_ones_come_back():
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    seen = []
    with handling_signals(lambda signum, frame: seen.append(signum), (signal.SIGINT, signal.SIGTERM)) as installed:
        assert installed == (signal.SIGINT, signal.SIGTERM)
        _deliver(signal.SIGTERM, lambda: seen)
        _deliver(signal.SIGINT, lambda: len(seen) == 2)
    assert seen == [signal.SIGTERM, signal.SIGINT]
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before


def test_an_ignored_signal_stays_ignored(sigint_ignored):
    seen = []
    with handling_signals(lambda signum, frame: seen.append(signum), (signal.SIGINT,)) as installed:
        assert installed == () and signal.getsignal(signal.SIGINT) is signal.SIG_IGN
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.1)
    assert seen == []
    ignore_between_runs((signal.SIGINT,))  # a sweep's worker started ignoring Ctrl-C keeps ignoring it
    with handling_signals(lambda signum, frame: seen.append(signum), (signal.SIGINT,)) as installed:
        assert installed == ()
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.1)
    assert seen == [] and signal.getsignal(signal.SIGINT) is signal.SIG_IGN


def test_a_signal_ignored_between_runs_is_handled_in_them(sigint_restored):
    seen = []
    ignore_between_runs((signal.SIGINT,))
    assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    with handling_signals(lambda signum, frame: seen.append(signum), (signal.SIGINT,)) as installed:
        assert installed == (signal.SIGINT,)
        _deliver(signal.SIGINT, lambda: seen)
    assert seen == [signal.SIGINT] and signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    ignore_between_runs((signal.SIGINT,))  # the next replica's: still handled inside the block
    with handling_signals(lambda signum, frame: seen.append(signum), (signal.SIGINT,)) as installed:
        assert installed == (signal.SIGINT,)


def test_nothing_is_installed_outside_the_main_thread():
    before = signal.getsignal(signal.SIGTERM)
    got = {}

    def job():
        with handling_signals(lambda signum, frame: None, (signal.SIGTERM,)) as installed:
            got["installed"] = installed
        with StopOnSigterm() as sigterm:  # a no-op there, not Python's ValueError
            got["stop"] = sigterm

    t = threading.Thread(target=job)
    t.start()
    t.join()
    assert got["installed"] == () and isinstance(got["stop"], StopOnSigterm)
    assert signal.getsignal(signal.SIGTERM) == before


def test_stop_on_sigterm_raises_terminated_once_then_ignore_swallows_it():
    before = signal.getsignal(signal.SIGTERM)
    raised = []
    with StopOnSigterm() as sigterm:
        try:
            _deliver(signal.SIGTERM, lambda: False, timeout=5.0)
        except Terminated as exc:
            raised.append(exc)
        assert len(raised) == 1 and isinstance(raised[0], KeyboardInterrupt)
        _deliver(signal.SIGTERM, lambda: False, timeout=0.2)  # the second one: swallowed, not raised
        sigterm.ignore()
    assert signal.getsignal(signal.SIGTERM) == before
    with StopOnSigterm() as sigterm:
        sigterm.ignore()  # the clean-up: a SIGTERM now is swallowed
        _deliver(signal.SIGTERM, lambda: False, timeout=0.2)
    assert signal.getsignal(signal.SIGTERM) == before
