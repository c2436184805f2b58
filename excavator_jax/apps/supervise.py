"""One process of a multi-process run, watched: the runtime's crash becomes one line.

When a process of a ``jax.distributed`` run dies, JAX's runtime ends the others from one of its
own threads (an abort with a native stack trace), which no Python code in that process can catch.
So the command line of a multi-process run starts its work in a child process
(:func:`run_watched`): the child's standard output passes through, its standard error too,
except the runtime's log lines (``E1224 12:00:00.000000 123 file.cc:45] ...``) and what follows
them; if the child then dies, this process prints one line naming the cause and exits 1. A
child that exits by itself passes its status on (and the held-back lines, if it succeeded).
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading

from excavator_jax.core.processes import run_stopped

__all__ = ["CHILD", "JOINED", "run_watched"]

#: Set in the child's environment: it runs the command itself.
CHILD = "EXCAVATOR_JAX_WATCHED"
#: The line the child writes to standard error once it has joined the run (not passed on).
JOINED = b"excavator-jax: joined the run\n"

#: A line of the runtime's log (``E1224 12:00:00.000000 123 file.cc:45] ...``); it may follow an
#: unfinished line of the child's (a progress bar) on the same line.
_RUNTIME_LINE = re.compile(rb"[EF]\d{4} \d\d:\d\d:\d\d\.\d+\s+\d+ [\w.+-]+:\d+\] ")


def _die_with_parent() -> None:
    """In the child, before it runs: the kernel kills it when this process dies (Linux), so a
    killed process leaves no orphan running."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


class _Filter:
    """Copies the child's standard error to ours until a runtime log line; keeps that line and
    everything after it (``held``), which the exit decides about."""

    def __init__(self, source):
        self.source, self.held, self.first, self.joined = source, [], None, False
        self.mid_line = False  # whether what was passed on ends within a line (a progress bar)
        self.errored = False  # whether the child printed its own one-line error

    def run(self) -> None:
        pending = b""
        while chunk := os.read(self.source.fileno(), 65536):
            pending += chunk
            *lines, pending = re.split(rb"(?<=[\n\r])", pending)
            for line in lines:
                self._line(line)
        if pending:
            self._line(pending)

    def ended_by_itself(self, status: int) -> bool:
        """Whether the child, ended with ``status``, ended by itself: successfully (the runtime's
        lines were not fatal after all), or saying why (its one-line error, passed on or held),
        or failing with no word from the runtime (a traceback, passed on). Else the runtime
        ended it (its lines, and no error of the child's), or a signal did."""
        said = self.errored or any(x.startswith(b"error: ") for x in self.held)
        return status == 0 or (status > 0 and (self.first is None or said))

    def cause(self) -> str:
        """The first sentence of the runtime's fatal line (else of its first line)."""
        fatal = [x for x in self.held if x.startswith(b"F") and _RUNTIME_LINE.match(x)]
        line = (fatal or [self.held[0]])[0].split(b"] ", 1)[1].decode(errors="replace")
        return line.strip().split(". ")[0].rstrip(".")

    def kept(self, status: int) -> bytes:
        """What of the held lines reaches our standard error when the child ended by itself with
        ``status``: all of them on success, else its one-line error alone; on a line of its own
        (after a line end when what was passed on stopped within a line, a progress bar)."""
        ours = b"".join(x for x in self.held if status == 0 or x.startswith(b"error: "))
        return b"\n" + ours if ours and self.mid_line else ours

    def _line(self, line: bytes) -> None:
        if line == JOINED:
            self.joined = True
            return
        if self.first is None and (found := _RUNTIME_LINE.search(line)):
            if found.start() > 0:  # after a line of the child's that has no end
                self._line(line[: found.start()])
                line = line[found.start() :]
            self.first = line
        if self.first is not None:
            self.held.append(line)
            return
        sys.stderr.buffer.write(line)
        sys.stderr.buffer.flush()
        self.mid_line = not line.endswith((b"\n", b"\r"))
        self.errored |= line.startswith(b"error: ")


def run_watched(argv: list[str], label: str, unjoined: str) -> int:
    """Run ``python -m excavator_jax ARGV`` as a watched child; returns the exit status.

    ``label`` names this process in the line printed when the child dies
    (``"process 1 of 2"``); ``unjoined`` is the line (a usage error, exit status 2) when it dies
    before it joined the run (the runtime ends a process that finds no coordinator)."""
    env = dict(os.environ, **{CHILD: "1"})
    child = subprocess.Popen(
        [sys.executable, "-m", "excavator_jax", *argv],
        env=env,
        stderr=subprocess.PIPE,
        preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None,
    )
    watch = _Filter(child.stderr)
    reader = threading.Thread(target=watch.run, daemon=True)
    reader.start()
    # Ctrl-C reaches the child from the terminal itself (one process group): not sent twice.
    # A termination (a scheduler's, a ``kill``) is passed on.
    previous = {
        signal.SIGINT: signal.signal(signal.SIGINT, signal.SIG_IGN),
        signal.SIGTERM: signal.signal(signal.SIGTERM, lambda sig, _: child.send_signal(sig)),
    }
    try:
        status = child.wait()
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    reader.join(timeout=5)
    if watch.ended_by_itself(status):
        sys.stderr.buffer.write(watch.kept(status))
        sys.stderr.flush()
        return status
    start = "\n" if watch.mid_line else ""  # the watcher's line on a line of its own
    if not watch.joined:
        print(f"{start}error: {unjoined}", file=sys.stderr)
        return 2
    if watch.first is not None:
        cause = f"JAX's distributed runtime stopped it: {watch.cause()}"
    else:
        cause = f"killed by signal {-status}" if status < 0 else f"exit status {status}"
    print(f"{start}error: {run_stopped(label, cause)}", file=sys.stderr)
    return 1
