"""Node processes of ``closed_loop``: started in sessions of their own, stopped however it ends.

``start`` runs a node with its output in a log file, in a session of its own (a terminal's Ctrl-C
or a group kill reaches only closed_loop). ``stop`` ends one: SIGINT, then SIGTERM, then SIGKILL.
``stop_all`` stops several in turn and holds back SIGINT, SIGTERM and SIGHUP until the last one is
stopped, so that no signal cuts the sequence short (review s9/diff M1). ``on_termination`` turns
SIGTERM and SIGHUP into :class:`Terminated`, which unwinds like Ctrl-C. ROS-free.
"""
from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import threading
from pathlib import Path


def start(cmd: list[str], env: dict, log: Path | None) -> subprocess.Popen:
    """Runs ``cmd`` in a session of its own, stdout and stderr into ``log`` (None: inherited)."""
    out = open(log, "w") if log is not None else None  # noqa: SIM115 - closed in stop
    proc = subprocess.Popen(cmd, env=env, stdout=out if out else None, stderr=subprocess.STDOUT if out else None,
                            text=True, start_new_session=True)
    proc.log_handle = out  # type: ignore[attr-defined]
    proc.log_path = log  # type: ignore[attr-defined]
    STARTED.append(proc)
    return proc


def stop(proc: subprocess.Popen | None) -> None:
    """Ends ``proc``'s session: SIGINT (10 s to finish), then SIGTERM (5 s), then SIGKILL (5 s)."""
    if proc is None:
        return
    for sig, wait in ((signal.SIGINT, 10.0), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
        if proc.poll() is not None:
            break
        try:
            os.killpg(proc.pid, sig)
            proc.wait(timeout=wait)
        except (subprocess.TimeoutExpired, ProcessLookupError, PermissionError):
            continue
    if getattr(proc, "log_handle", None):
        proc.log_handle.close()


#: every node process this closed_loop started (``start``): what "the nodes are stopped" is checked against
STARTED: list[subprocess.Popen] = []


def still_running() -> list[str]:
    """The processes closed_loop started that have not ended: their log name (or program) and pid."""
    return [f"{Path(p.log_path).stem if p.log_path else p.args[0]} (pid {p.pid})" for p in STARTED
            if p.poll() is None]


@contextlib.contextmanager
def signals_deferred():
    """Holds back SIGINT, SIGTERM and SIGHUP while the nodes are stopped, then raises what arrived.

    A signal that arrived while the nodes were being stopped used to raise inside ``proc.wait()`` and
    cut the stop sequence short, leaving the remaining nodes running (review s9/diff M1). In here each
    such signal is only noted; once the block is done, the first one is raised as it would have been
    (``KeyboardInterrupt`` for SIGINT, ``Terminated`` for SIGTERM and SIGHUP). A recording handler
    rather than ``pthread_sigmask``: a signal sent to the process can be delivered to any thread.
    Only the main thread can set handlers; elsewhere (no handler of ours there) it changes nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    arrived: list[int] = []
    previous = {sig: signal.signal(sig, lambda signum, frame: arrived.append(signum))
                for sig in (signal.SIGINT, *TERMINATION_SIGNALS)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        for sig in arrived:  # in order, each through the handler it would have met (ours raise)
            if callable(previous[sig]):
                previous[sig](sig, None)
            elif previous[sig] == signal.SIG_DFL:
                signal.raise_signal(sig)


def stop_all(*procs: subprocess.Popen | None) -> None:
    """Stops each process in turn (``stop``); a SIGINT, SIGTERM or SIGHUP meanwhile is raised only after the last."""
    with signals_deferred():
        for proc in procs:
            stop(proc)


class Terminated(BaseException):
    """SIGTERM or SIGHUP arrived: unwinds like Ctrl-C, so the ``finally`` blocks stop every node."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


#: signals that end closed_loop and its nodes; SIGINT (Ctrl-C) is Python's KeyboardInterrupt
TERMINATION_SIGNALS = (signal.SIGTERM, signal.SIGHUP)


def on_termination(signum, frame) -> None:
    for sig in TERMINATION_SIGNALS:  # a second signal must not cut the shutdown of the nodes short
        signal.signal(sig, signal.SIG_IGN)
    raise Terminated(signum)


def stopped_state() -> str:
    """'the nodes are stopped', checked: or which of them are still running."""
    left = still_running()
    return "the nodes are stopped" if not left else f"still running (stop them by hand): {', '.join(left)}"
