"""A stop signal that arrives while the garbage collector runs a callback is not lost.

Python runs a signal's handler between two bytecodes of the main thread, possibly inside a
weakref callback or a finaliser, where the handler's exception cannot propagate ("Exception
ignored in …"). :mod:`softtrack_cli.processes` raises the same signal again outside it. Each
case runs in a fresh interpreter: the signal arrives inside a weakref callback, then the main
code sleeps; a lost stop would print "lost" after the sleep.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

_PRELUDE = """
import os, signal, time, weakref

class Thing:
    pass

def callback(ref):
    os.kill(os.getpid(), SIGNUM)   # the handler runs at one of the next bytecodes, in here
    total = 0
    for i in range(10000):
        total += i

def collect_with_a_signal_inside():
    thing = Thing()
    keep = weakref.ref(thing, callback)
    del thing                      # the callback runs now
    time.sleep(3.0)
    return keep
"""


def _run(body: str, signum: int) -> subprocess.CompletedProcess:
    code = f"SIGNUM = {signum}\n" + textwrap.dedent(_PRELUDE) + textwrap.dedent(body)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)


def test_sigterm_inside_a_callback_still_terminates_the_command():
    signum = 15
    proc = _run("""
        from softtrack_cli.errors import Terminated
        from softtrack_cli.processes import terminate_like_interrupt
        with terminate_like_interrupt():
            try:
                collect_with_a_signal_inside()
                print("lost")
            except Terminated as exc:
                print("terminated", exc.signum)
        """, signum)
    assert proc.stdout.split() == ["terminated", str(signum)], proc.stdout + proc.stderr
    assert proc.stderr == ""


def test_ctrl_c_inside_a_callback_still_interrupts_the_command():
    proc = _run("""
        from softtrack_cli.processes import terminate_like_interrupt
        with terminate_like_interrupt():
            try:
                collect_with_a_signal_inside()
                print("lost")
            except KeyboardInterrupt:
                print("interrupted")
        """, 2)
    assert proc.stdout.split() == ["interrupted"], proc.stdout + proc.stderr
    assert proc.stderr == ""


@pytest.mark.parametrize("signum", [2, 15])
def test_a_stop_inside_a_callback_still_interrupts_a_workers_stage(signum):
    proc = _run("""
        from softtrack_cli.processes import init_worker, stage_running, stop_signal
        init_worker(os.getppid())
        try:
            with stage_running():
                collect_with_a_signal_inside()
            print("lost")
        except KeyboardInterrupt:
            print("interrupted", stop_signal())
        """, signum)
    assert proc.stdout.split() == ["interrupted", str(signum)], proc.stdout + proc.stderr
    assert proc.stderr == ""


def test_other_unraisable_exceptions_are_still_reported():
    """The hook passes anything that is not a swallowed stop to the hook before it."""
    proc = _run("""
        from softtrack_cli.processes import terminate_like_interrupt

        class Broken:
            def __del__(self):
                raise ValueError("from a finaliser")

        with terminate_like_interrupt():
            Broken()
            print("went on")
        """, 15)
    assert proc.stdout.strip() == "went on"
    assert "ValueError: from a finaliser" in proc.stderr
