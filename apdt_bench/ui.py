"""`apdt ui`: the MLflow server over the results DB, ready before its link is printed, and never outliving
the command that started it.

The server does not run under `apdt ui` directly but under a guard (`python -m apdt_bench.ui GUARD ...`),
the leader of a process group of its own that holds MLflow and every worker MLflow starts. The guard ends
that whole group when `apdt ui` ends in any way: a signal it forwards, or, after `kill -9`, the end of
the pipe `apdt ui` holds open (and the kernel's parent-death signal as a second line). MLflow's banners
and warnings go to a log file unless asked for.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import select
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Callable
from pathlib import Path

GRACE_S = 8.0
"""How long the server's group has after SIGTERM before it is killed."""
PR_SET_PDEATHSIG = 1


class ServerError(RuntimeError):
    """The server exited or did not answer in time; the message names the port and the log."""


def port_in_use(host: str, port: int) -> bool:
    with socket.socket() as probe:
        probe.settimeout(1.0)
        return probe.connect_ex((host, port)) == 0


def _die_with_parent() -> None:
    """In the guard, before exec: the kernel sends SIGTERM when `apdt ui` dies (Linux only)."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def start(command: list[str], log: Path | None, env: dict[str, str]) -> subprocess.Popen:
    """The guard with `command` under it, in a new session; its stdin is the pipe whose end (when this
    process dies) tells it to stop. `log`: where the server's output goes (None: this terminal)."""
    if log is not None:
        log.parent.mkdir(parents=True, exist_ok=True)
    output = open(log, "ab") if log is not None else None  # noqa: SIM115  closed below, the guard has it
    try:
        return subprocess.Popen([sys.executable, "-m", "apdt_bench.ui", "GUARD", *command], env=env,
                                stdin=subprocess.PIPE, stdout=output, stderr=output,
                                start_new_session=True, preexec_fn=_die_with_parent)
    finally:
        if output is not None:
            output.close()


def stop(guard: subprocess.Popen) -> None:
    """End the guard's whole group: SIGTERM, then SIGKILL after the grace time."""
    if guard.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(guard.pid, signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            guard.wait(timeout=GRACE_S + 2)
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(guard.pid, signal.SIGKILL)  # workers the guard could not reap


def wait_ready(guard: subprocess.Popen, host: str, port: int, timeout_s: float, log: Path | None) -> None:
    """Poll the server's /health until it answers; a ServerError when the guard exits or time runs out."""
    url = f"http://{host}:{port}/health"
    seen = f"; its output is in {log}" if log else ""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if guard.poll() is not None:
            raise ServerError(f"the MLflow server on port {port} exited (code {guard.returncode}) before it "
                              f"answered{seen}")
        with contextlib.suppress(OSError), urllib.request.urlopen(url, timeout=2) as response:
            if response.status == 200:
                return
        time.sleep(0.25)
    raise ServerError(f"the MLflow server did not answer on {url} within {timeout_s:g} s{seen}; try "
                      "--ready-timeout with more seconds on a loaded machine")


def serve(command: list[str], host: str, port: int, log: Path | None, env: dict[str, str],
          timeout_s: float, ready: Callable[[], None]) -> int:
    """Run the server until it exits or this process gets SIGTERM/SIGINT; `ready()` once it answers."""
    guard: subprocess.Popen | None = None

    def on_signal(signum, _frame) -> None:
        if guard is not None:
            stop(guard)
        raise SystemExit(128 + signum)

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        guard = start(command, log, env)
        try:
            wait_ready(guard, host, port, timeout_s, log)
        except ServerError:
            stop(guard)
            raise
        ready()
        return guard.wait()
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        if guard is not None and guard.poll() is None:
            stop(guard)


# ------------------------------------------------------------------------------------------------ the guard
def _others_in_group() -> list[int]:
    """The processes of the guard's group but the guard (Linux's /proc; elsewhere none are found)."""
    group, me, found = os.getpgid(0), os.getpid(), []
    for entry in Path("/proc").glob("[0-9]*/stat"):
        with contextlib.suppress(OSError, ValueError, IndexError):
            fields = entry.read_text().rpartition(")")[2].split()  # state, ppid, pgrp, ...
            pid = int(entry.parent.name)
            if int(fields[2]) == group and pid != me and fields[0] != "Z":
                found.append(pid)
    return found


def _end_group(server: subprocess.Popen) -> None:
    """SIGTERM to every other process of this group, SIGKILL to what is left after the grace."""
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # the group's SIGTERM reaches the guard too
    with contextlib.suppress(ProcessLookupError):
        os.killpg(os.getpgid(0), signal.SIGTERM)
    deadline = time.monotonic() + GRACE_S
    while time.monotonic() < deadline and _others_in_group():
        server.poll()  # reaps the server once it exits
        time.sleep(0.2)
    for pid in _others_in_group():
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    server.poll()


def guard(command: list[str]) -> int:
    """Start `command` in this (new) process group; end the whole group when stdin closes (the caller
    died, `kill -9` included), on SIGTERM/SIGINT, or when the server exits."""
    server = subprocess.Popen(command, stdin=subprocess.DEVNULL)
    stopping = []
    for s in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        signal.signal(s, lambda *_: stopping.append(True))
    while not stopping and server.poll() is None:
        with contextlib.suppress(InterruptedError):
            readable, _, _ = select.select([sys.stdin], [], [], 0.5)
            if readable and not os.read(sys.stdin.fileno(), 1024):
                break  # EOF: `apdt ui` is gone
    code = server.poll()
    _end_group(server)
    return code if code is not None else 0


if __name__ == "__main__" and sys.argv[1:2] == ["GUARD"]:
    sys.exit(guard(sys.argv[2:]))
