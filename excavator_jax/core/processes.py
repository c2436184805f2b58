"""Runs over many processes: JAX's multi-controller runtime (``jax.distributed``).

One command is started N times (one process per host, or per core on one machine), each with
its own devices. :func:`connect` joins the processes through ``jax.distributed.initialize``
(the coordinator's ``HOST:PORT``, their count and this one's index, given or detected from a
cluster's environment: Slurm, Open MPI, ...). From then on :func:`current` is this process's
:class:`Processes`, and the library's long loops share their work through it:

* :meth:`Processes.share` runs the items of a list ``i, i + N, ...`` here and the others on
  the other processes, and yields every item's result in order on every process (each result
  travels through the runtime's key-value store), so the code after a shared loop is the same
  everywhere: an evaluation's chunks, a calibration's fits, a study's evaluation blocks;
* :meth:`Processes.broadcast` gives every process what process 0 decided (the chunks already
  finished, when a run resumes);
* :meth:`Processes.barrier` waits for every process (a study's seeds, written to a shared
  folder, are read by all once each is done);
* process 0 (:attr:`Processes.main`) alone writes the outputs.

Every process calls these in the same order (the multi-controller model: the same program
everywhere), which numbers them alike without any message. Results equal a single-process
run's: each item runs exactly as it would there, on this process's own (local) devices.

Faults: the runtime's heartbeats find a process that died within ``heartbeat_s``
(:data:`HEARTBEAT_S` by default) and stop the others, which the command line turns into one
line each (``apps.supervise``); a wait for another process's result gives up after
``wait_s`` (:data:`WAIT_S`). This module imports JAX only when a run has several processes.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import os
import re
from collections.abc import Callable, Iterable, Iterator
from typing import Any

import numpy as np

from excavator_jax.core.errors import InputError, UsageError

__all__ = [
    "CONNECT_S",
    "HEARTBEAT_S",
    "LAUNCHERS",
    "WAIT_S",
    "LostProcess",
    "Processes",
    "alone",
    "arrays_from_bytes",
    "arrays_to_bytes",
    "check_flags",
    "connect",
    "current",
    "detected",
    "unjoined",
    "processes_record",
    "run_stopped",
]

#: Seconds a process waits for the others to join (``jax.distributed``'s initialization).
CONNECT_S = 300
#: Seconds after which the runtime declares a silent process dead and stops the run.
HEARTBEAT_S = 60
#: Seconds a process waits for another's share of a loop (one item: a chunk of episodes, a fit).
WAIT_S = 6 * 3600

#: Variables of the launchers whose jobs JAX's detection reads (Slurm's ``srun``, Open MPI's
#: ``mpirun``, Kubernetes, Cloud TPU): without any of them a run is a single process.
LAUNCHERS = (
    "SLURM_STEP_NODELIST",
    "OMPI_MCA_orte_hnp_uri",
    "KUBERNETES_SERVICE_HOST",
    "TPU_WORKER_HOSTNAMES",
)

_ADDRESS = re.compile(r"^(\[[0-9a-fA-F:]+\]|[A-Za-z0-9_.-]+):(\d{1,5})$")


def _seconds(name: str, default: float) -> float:
    text = os.environ.get(name)
    if text is None:
        return default
    try:
        value = float(text)
    except ValueError:
        raise UsageError(f"{name}: expected seconds, got {text!r}") from None
    if not value > 0:
        raise UsageError(f"{name}: expected a positive number of seconds, got {text}")
    return value


class LostProcess(RuntimeError):
    """Another process of the run is gone (or silent past the waits' timeout): this one stops."""


def run_stopped(label: str, cause: str) -> str:
    """The line a process prints when the run stops under it (``label``: "process I of N")."""
    return (
        f"{label}: the run stopped ({cause}); another process of the run died or the "
        "coordinator went away: rerun the same command on every process to resume"
    )


def _timed_out(err: Exception) -> bool:
    """Whether the runtime's error is its wait running out (else the coordinator is gone)."""
    return "DEADLINE_EXCEEDED" in str(err)


@dataclasses.dataclass
class Processes:
    """This process's place in a run over ``count`` processes (``index`` 0 the main one).

    ``client`` is the runtime's key-value client (``None`` for a single process). Its methods
    are collective: every process calls them in the same order, with the same arguments.
    """

    count: int = 1
    index: int = 0
    client: Any = None
    wait_s: float = WAIT_S
    _calls: int = 0

    @property
    def main(self) -> bool:
        """Whether this is process 0, the one that writes the outputs."""
        return self.index == 0

    def owner(self, item: int) -> int:
        """The process that runs item ``item`` of a shared loop."""
        return item % self.count

    def _key(self, name: str) -> str:
        self._calls += 1
        return f"excavator_jax/{self._calls}/{name}"

    def _get(self, key: str, what: str) -> bytes:
        try:
            return self.client.blocking_key_value_get_bytes(key, int(self.wait_s * 1000))
        except Exception as err:  # the runtime's own error type
            raise self._lost(err, f"waiting for {what}") from None

    def _lost(self, err: Exception, doing: str) -> LostProcess:
        first = str(err).splitlines()[0]
        if _timed_out(err):
            cause = f"gave up {doing} after {self.wait_s:g} s, EXCAVATOR_JAX_WAIT_S: {first}"
        else:
            cause = f"the coordinator was lost while {doing}: {first}"
        return LostProcess(run_stopped(f"process {self.index} of {self.count}", cause))

    def share(
        self,
        items: Iterable,
        compute: Callable[[Any], Any],
        encode: Callable[[Any], bytes],
        decode: Callable[[bytes], Any],
        name: str,
        *,
        main: bool = False,
    ) -> Iterator:
        """``compute(item)`` for every item, yielded in order on every process: item ``i``
        computed by process ``i % count`` (with ``main``, by process 0: what only it has, e.g.
        the chunks it finds finished) and sent to the others (``encode`` / ``decode``).

        Items go in rounds of ``count``: each process first computes its items of the round,
        then collects the round's others, so the processes work side by side.
        """
        items = list(items)
        if self.count == 1:
            return map(compute, items)
        # The key now, not when the loop first runs: every process numbers its calls alike
        # however it consumes them.
        return self._rounds(items, compute, encode, decode, name, self._key(name), main)

    def _rounds(self, items, compute, encode, decode, name, base, main) -> Iterator:
        owner = (lambda i: 0) if main else self.owner
        for first in range(0, len(items), self.count):
            block = range(first, min(first + self.count, len(items)))
            mine = {}
            for i in block:
                if owner(i) == self.index:
                    mine[i] = compute(items[i])
                    self.client.key_value_set_bytes(f"{base}/{i}", encode(mine[i]))
            for i in block:
                if i in mine:
                    yield mine.pop(i)
                else:
                    what = f"item {i} of {name} from process {owner(i)}"
                    yield decode(self._get(f"{base}/{i}", what))

    def broadcast(self, value: Any, name: str) -> Any:
        """Process 0's ``value`` (JSON-able) on every process."""
        if self.count == 1:
            return value
        key = self._key(name)
        if self.main:
            self.client.key_value_set_bytes(key, json.dumps(value).encode())
            return value
        return json.loads(self._get(key, f"{name} from process 0"))

    def barrier(self, name: str) -> None:
        """Wait until every process has come here."""
        if self.count == 1:
            return
        key = self._key(name)
        try:
            self.client.wait_at_barrier(key, int(self.wait_s * 1000))
        except Exception as err:
            raise self._lost(err, f"waiting for the others at {name}") from None


_current = Processes()


def current() -> Processes:
    """This process's :class:`Processes` (a single process unless :func:`connect` joined more)."""
    return _current


@contextlib.contextmanager
def alone():
    """Within: this process works on its own (a study's seed that it runs by itself), so the
    shared loops inside run locally."""
    global _current
    outer, _current = _current, Processes()
    try:
        yield
    finally:
        _current = outer


def processes_record() -> dict[str, int]:
    """``{"processes", "devices"}``: the run's process count and the devices of all of them,
    for the output JSONs."""
    import jax

    return {"processes": _current.count, "devices": jax.device_count()}


def check_flags(coordinator: str | None, num_processes: int | None, process_id: int | None):
    """Validate ``--coordinator HOST:PORT --num-processes N --process-id I``: all three or none
    (none: a single process, or what a cluster's environment says, see :func:`connect`).

    Raises:
      UsageError: a malformed address, a count below 1, an index outside ``0 .. N - 1``, or
        only some of the three.
    """
    given = {
        "--coordinator": coordinator,
        "--num-processes": num_processes,
        "--process-id": process_id,
    }
    if all(v is None for v in given.values()):
        return
    missing = [flag for flag, v in given.items() if v is None]
    if missing:
        raise UsageError(
            f"{', '.join(missing)}: needed with {', '.join(set(given) - set(missing))}"
        )
    match = _ADDRESS.match(coordinator)
    if match is None or not 0 < int(match.group(2)) < 65536:
        raise UsageError(f"--coordinator: expected HOST:PORT, got {coordinator!r}")
    if num_processes < 1:
        raise UsageError(f"--num-processes: expected at least 1, got {num_processes}")
    if not 0 <= process_id < num_processes:
        raise UsageError(
            f"--process-id: expected 0 to {num_processes - 1} with --num-processes "
            f"{num_processes}, got {process_id}"
        )


def detected() -> tuple[str, int, int] | None:
    """The coordinator, count and index a cluster's environment gives (JAX's own detection:
    Slurm, Open MPI, Kubernetes, Cloud TPU), or None outside a cluster or in a one-process job.
    Outside one (none of :data:`LAUNCHERS` set) JAX is not imported."""
    if not any(name in os.environ for name in LAUNCHERS):
        return None
    from jax._src import clusters  # the detection jax.distributed.initialize uses

    for env in clusters.ClusterEnv._cluster_types:
        if env.opt_in_only_method or not env.is_env_present():
            continue
        count = env.get_process_count()
        if count is None or count < 2:
            return None
        return env.get_coordinator_address(CONNECT_S, None), count, env.get_process_id()
    return None


def unjoined(coordinator: str, num_processes: int, process_id: int) -> str:
    """What a process that could not join its run says (a usage error: the address, the
    port, or the processes' count and indices are wrong, or process 0 is not running)."""
    connect_s = _seconds("EXCAVATOR_JAX_CONNECT_S", CONNECT_S)
    return (
        f"--coordinator {coordinator}: process {process_id} of {num_processes} could not join "
        f"the run within {connect_s:g} s (is process 0 running there, with the same "
        "--num-processes?)"
    )


def connect(
    coordinator: str | None = None,
    num_processes: int | None = None,
    process_id: int | None = None,
) -> Processes:
    """Join this run's processes (``jax.distributed.initialize``) before JAX's backend starts.

    With no arguments, a cluster's environment decides (a job of one process, or no cluster:
    this process runs alone). Timeouts come from ``EXCAVATOR_JAX_CONNECT_S`` (:data:`CONNECT_S`),
    ``EXCAVATOR_JAX_HEARTBEAT_S`` (:data:`HEARTBEAT_S`) and ``EXCAVATOR_JAX_WAIT_S``
    (:data:`WAIT_S`).

    Raises:
      UsageError: bad flags (:func:`check_flags`), or no coordinator answered in time.
    """
    global _current
    check_flags(coordinator, num_processes, process_id)
    connect_s = _seconds("EXCAVATOR_JAX_CONNECT_S", CONNECT_S)
    heartbeat_s = _seconds("EXCAVATOR_JAX_HEARTBEAT_S", HEARTBEAT_S)
    wait_s = _seconds("EXCAVATOR_JAX_WAIT_S", WAIT_S)
    if coordinator is None:
        found = detected()
        if found is None:
            return _current
        coordinator, num_processes, process_id = found
    if num_processes == 1:
        return _current
    import jax
    from jax._src import distributed

    try:
        jax.distributed.initialize(
            coordinator,
            num_processes,
            process_id,
            initialization_timeout=max(1, int(connect_s)),
            heartbeat_timeout_seconds=max(1, int(heartbeat_s)),
        )
    except Exception as err:  # the runtime's (it may also end the process itself: see
        # ``apps.supervise``, which then prints :func:`unjoined`)
        raise UsageError(
            f"{unjoined(coordinator, num_processes, process_id)} ({str(err).splitlines()[0]})"
        ) from None
    # Arrays made without a device (the environment's constants, ...) go to this process's
    # own first device, not to the run's first (process 0's, which no other process can read).
    jax.config.update("jax_default_device", jax.local_devices()[0])
    if jax.default_backend() == "cpu":
        _cache_on_every_process()
    _current = Processes(num_processes, process_id, distributed.global_state.client, wait_s)
    return _current


def _cache_on_every_process() -> None:
    """Let every process write its programs to JAX's persistent compilation cache.

    JAX writes the cache from process 0 only (``jax._src.compiler._cache_write``), so that many
    hosts do not write one entry to a shared filesystem. That suits accelerators, whose cache
    key leaves the device assignment out, so process 0's entries serve everyone. On a CPU the key
    holds the device assignment, so the programs of process ``i`` (on its own devices) never match
    process 0's entries, and without this it would compile them afresh in every run (measured:
    the IRL agent's evaluation, 84 s of its first chunk in a rerun, against 20 s on process 0).
    Their keys differ from process to process, so no two processes write one entry.
    """
    from jax._src import compilation_cache, compiler, distributed
    from jax._src import config as jax_config

    if getattr(compiler._cache_write, "every_process", False):
        return
    write_on_process_0 = compiler._cache_write

    def write(cache_key, compile_time_secs, module_name, backend, executable, host_callbacks):
        minimum = jax_config.persistent_cache_min_compile_time_secs.value
        first = distributed.global_state.process_id == 0
        if first or host_callbacks or compile_time_secs < minimum:
            return write_on_process_0(
                cache_key, compile_time_secs, module_name, backend, executable, host_callbacks
            )
        try:
            compilation_cache.put_executable_and_time(
                cache_key, module_name, executable, backend, int(compile_time_secs)
            )
        except Exception:  # as JAX's own: a failed write only costs a compilation later
            pass

    write.every_process = True
    compiler._cache_write = write


def arrays_to_bytes(arrays: dict[str, Any]) -> bytes:
    """A flat ``{name: array}`` as ``.npz`` bytes (what :meth:`Processes.share` sends); a
    ``None`` value is left out."""
    buffer = io.BytesIO()
    np.savez(buffer, **{k: np.asarray(v) for k, v in arrays.items() if v is not None})
    return buffer.getvalue()


def arrays_from_bytes(data: bytes) -> dict[str, np.ndarray]:
    """The ``{name: array}`` of :func:`arrays_to_bytes`."""
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as f:
            return {k: f[k] for k in f.files}
    except (ValueError, OSError) as err:
        raise InputError(f"a share from another process is not an .npz: {err}") from None
