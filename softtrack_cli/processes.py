"""Processes and signals: workers that die with their parent, and SIGTERM handled like Ctrl-C.

``softtrack run --jobs N`` runs stages in worker processes (:mod:`.pipeline`). Two rules keep
the artifact folder consistent whatever happens to the parent:

- **a worker dies with its parent.** On Linux the kernel delivers SIGKILL to the worker the
  moment its parent process ends (``prctl(PR_SET_PDEATHSIG)``, set in the worker itself, then a
  check that the parent did not end before it was set); elsewhere a watchdog thread polls the
  parent's pid and ends the worker within :data:`WATCHDOG_PERIOD_S`;
- **an orphan writes nothing.** Every file is written to a temporary name and renamed
  (:func:`softtrack_cli.artifacts.atomic_target`); the rename first checks
  :func:`orphaned`, which is exact on every POSIX system: once the parent has ended, the
  worker's parent pid is no longer the one it was started with.

SIGTERM is handled as SIGINT is: :func:`terminate_like_interrupt` makes it raise
:class:`~softtrack_cli.errors.Terminated` in the main thread, so the running stage unwinds,
its temporary files are removed, and the command exits with 143 and a message.

**A stop signal is never lost.** Python runs a signal's handler between two bytecodes of the
main thread, which may be inside a finaliser or a weakref callback run by the garbage
collector; an exception raised there cannot propagate: Python prints it as "Exception
ignored in …" with a traceback and goes on as if no signal had come. While a handler of this
module is installed, :func:`_redeliver_swallowed` (``sys.unraisablehook``) recognises such a
swallowed stop, prints nothing and sends the same signal again, so that its handler runs
once the callback is over.
"""

from __future__ import annotations

import _thread
import contextlib
import os
import signal
import sys
import threading
from typing import Iterator

from .errors import Terminated

#: How often a worker without PR_SET_PDEATHSIG checks that its parent is alive, s.
WATCHDOG_PERIOD_S: float = 0.2

#: ``prctl`` option that asks for a signal when the parent ends (linux/prctl.h).
_PR_SET_PDEATHSIG = 1

#: The pid of the process that started this worker (None in the main process).
_parent_pid: int | None = None


def orphaned() -> bool:
    """True in a worker whose parent process has ended (always False in the main process)."""
    return _parent_pid is not None and os.getppid() != _parent_pid


def _set_parent_death_signal(signum: int) -> bool:
    """Ask the Linux kernel for ``signum`` when the parent ends; False where unavailable."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, int(signum), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _watch_parent() -> None:
    """The fallback of PR_SET_PDEATHSIG: end this process once the parent has ended."""
    import time

    while not orphaned():
        time.sleep(WATCHDOG_PERIOD_S)
    os._exit(128 + signal.SIGKILL)


def die_with_parent(parent_pid: int) -> None:
    """Make this worker process end when ``parent_pid`` (its parent) ends.

    Call it first in the worker. After it, :func:`orphaned` tells whether the parent ended.
    """
    global _parent_pid
    _parent_pid = int(parent_pid)
    if not _set_parent_death_signal(signal.SIGKILL):
        threading.Thread(target=_watch_parent, name="softtrack-parent-watch", daemon=True).start()
    if orphaned():  # the parent ended before the death signal was armed
        os._exit(128 + signal.SIGKILL)


#: Attribute that marks an exception raised by a stop-signal handler of this module.
_SIGNAL_MARK = "softtrack_stop_signal"


def _marked(exc: BaseException, signum: int) -> BaseException:
    setattr(exc, _SIGNAL_MARK, int(signum))
    return exc


def _redeliver_swallowed(unraisable) -> None:
    """``sys.unraisablehook``: a stop raised where it could not propagate is raised again.

    ``unraisable.exc_value`` marked by :func:`_marked` was raised by a handler of this module
    inside a finaliser or a callback (see the module's docstring): the same signal is sent to
    this process again, and its handler runs in the main thread once the callback is over.
    Anything else goes to the hook that was there before.
    """
    signum = getattr(unraisable.exc_value, _SIGNAL_MARK, 0)
    if not signum:
        _previous_unraisablehook(unraisable)
        return
    global _raised
    _raised = False  # the worker's handler may raise again
    # From another thread: raised here, the handler would run at once, inside this hook, and
    # be swallowed again; sent from a thread, it runs in the main thread once this returns.
    _thread.start_new_thread(os.kill, (os.getpid(), signum))


_previous_unraisablehook = sys.unraisablehook


def _install_redelivery() -> None:
    global _previous_unraisablehook
    if sys.unraisablehook is not _redeliver_swallowed:
        _previous_unraisablehook = sys.unraisablehook
        sys.unraisablehook = _redeliver_swallowed


def _raise_terminated(signum: int, frame) -> None:
    raise _marked(Terminated(signum), signum)


def _raise_interrupt(signum: int, frame) -> None:
    """Python's own Ctrl-C, marked so that a swallowed one is sent again."""
    raise _marked(KeyboardInterrupt(), signum)


@contextlib.contextmanager
def terminate_like_interrupt() -> Iterator[None]:
    """While inside, SIGTERM raises :class:`Terminated` in the main thread, SIGINT raises
    ``KeyboardInterrupt`` as Python's default does, and neither is lost in a callback (from
    the main thread only; elsewhere a no-op)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _install_redelivery()
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    previous_int = signal.getsignal(signal.SIGINT)
    if previous_int is signal.default_int_handler:  # an ignored SIGINT stays ignored
        signal.signal(signal.SIGINT, _raise_interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
        if previous_int is signal.default_int_handler:
            signal.signal(signal.SIGINT, previous_int)


def worker_processes(pool) -> list:
    """The worker processes of a ``ProcessPoolExecutor`` now (read before its ``shutdown``,
    which forgets them)."""
    return list((getattr(pool, "_processes", None) or {}).values())


def signal_processes(processes, signum: int) -> None:
    """Send ``signum`` to each live process of ``processes`` (SIGTERM: stop the running
    stage cleanly; SIGKILL: end it at once); one that has ended already is skipped."""
    for process in processes:
        with contextlib.suppress(OSError, ValueError, AttributeError):
            if process.is_alive():
                os.kill(process.pid, signum)


# --------------------------------------------------------------------------------------
# inside a worker of ``run --jobs N``
# --------------------------------------------------------------------------------------

#: The signal that asked this worker to stop (0: none yet).
_stop_signal = 0
#: True while the worker runs a stage (a stop signal then interrupts it).
_in_stage = False
#: True once the running stage has been interrupted (a second signal does not interrupt its
#: clean-up); reset when that interruption was swallowed by a callback.
_raised = False


def _worker_signal(signum: int, frame) -> None:
    """SIGINT or SIGTERM in a worker: interrupt the running stage once; when idle, remember
    it so that no stage starts after it."""
    global _stop_signal, _raised
    _stop_signal = _stop_signal or signum
    if _in_stage and not _raised:
        _raised = True
        raise _marked(KeyboardInterrupt(), signum)


def init_worker(parent_pid: int) -> None:
    """Initializer of a worker process: die with the parent, stop on SIGINT or SIGTERM."""
    die_with_parent(parent_pid)
    _install_redelivery()
    signal.signal(signal.SIGINT, _worker_signal)
    signal.signal(signal.SIGTERM, _worker_signal)


def stop_signal() -> int:
    """The signal that asked this worker to stop, or 0."""
    return _stop_signal


@contextlib.contextmanager
def stage_running() -> Iterator[None]:
    """Mark the worker as running a stage: a stop signal now raises KeyboardInterrupt."""
    global _in_stage, _raised
    if _stop_signal:
        raise KeyboardInterrupt
    _in_stage, _raised = True, False
    try:
        yield
    finally:
        _in_stage = False
