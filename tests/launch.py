"""Launching the command line as several processes of one run on the loopback, for the tests
of ``core.processes`` (``test_processes.py``, ``test_study.py``)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import tempfile

#: What every child process gets: one CPU device, quick fault detection.
ENV = dict(
    os.environ,
    EXCAVATOR_JAX_CPU_DEVICES="1",
    EXCAVATOR_JAX_HEARTBEAT_S="10",
    EXCAVATOR_JAX_CONNECT_S="60",
)


def port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start(argv, count: int, cwd, env=ENV) -> list[subprocess.Popen]:
    """``excavator-jax ARGV`` as ``count`` processes of one run (their output in temporary
    files: a pipe that fills would stall a process, and with it the others)."""
    flags = ["--coordinator", f"127.0.0.1:{port()}", "--num-processes", str(count)]
    procs = []
    for i in range(count):
        out, err = tempfile.TemporaryFile("w+"), tempfile.TemporaryFile("w+")
        argv_i = [sys.executable, "-m", "excavator_jax", *argv, *flags, "--process-id", str(i)]
        proc = subprocess.Popen(argv_i, cwd=cwd, env=env, stdout=out, stderr=err, text=True)
        proc.files = (out, err)
        procs.append(proc)
    return procs


def finish(procs, timeout=900) -> list[tuple[int, str, str]]:
    """Each process's ``(exit status, standard output, standard error)``, once all ended."""
    done = []
    try:
        for p in procs:
            p.wait(timeout)
            texts = []
            for f in p.files:
                f.seek(0)
                texts.append(f.read())
                f.close()
            done.append((p.returncode, *texts))
    finally:
        for p in procs:  # none left running after a failed test
            if p.poll() is None:
                p.kill()
    return done


def run(argv, count, cwd) -> list[tuple[int, str, str]]:
    """:func:`finish` of :func:`start`; one process: the plain command line."""
    if count == 1:
        done = subprocess.run(
            [sys.executable, "-m", "excavator_jax", *argv],
            cwd=cwd,
            env=ENV,
            capture_output=True,
            text=True,
            timeout=900,
        )
        return [(done.returncode, done.stdout, done.stderr)]
    return finish(start(argv, count, cwd))


def without_run_facts(record: dict) -> dict:
    """A record less what differs between runs by design: times, load, compilation, process
    counts."""
    drop = {"timing_s", "load_average", "compile", "processes", "devices"}
    return {k: v for k, v in record.items() if k not in drop}
