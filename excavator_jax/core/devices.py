"""JAX's CPU devices for the command line: one per core, chosen before JAX's backend starts."""

from __future__ import annotations

import os
import sys

from excavator_jax.core.errors import UsageError

__all__ = ["use_host_cores"]


def use_host_cores() -> None:
    """Give JAX one CPU device per core (before its backend starts), so that evaluations and
    demos run one episode pool per core (``rollout.ChunkRunner``); results are the same on any
    number of devices. ``EXCAVATOR_JAX_CPU_DEVICES=N`` sets the count (1: a single device); a
    device count already in ``XLA_FLAGS``, or in ``JAX_NUM_CPU_DEVICES`` when
    ``EXCAVATOR_JAX_CPU_DEVICES`` is not set, is left alone.

    Before JAX is imported this only sets ``JAX_NUM_CPU_DEVICES``, which JAX reads when it is:
    a command that ends at its parser (``--help``, a usage error) never imports JAX."""
    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return
    text = os.environ.get("EXCAVATOR_JAX_CPU_DEVICES")
    if text is None:
        if "JAX_NUM_CPU_DEVICES" in os.environ:
            return
        text = str(os.cpu_count() or 1)
    try:
        count = int(text)
    except ValueError:
        raise UsageError(f"EXCAVATOR_JAX_CPU_DEVICES: expected an integer, got {text!r}") from None
    if count < 1:
        raise UsageError(f"EXCAVATOR_JAX_CPU_DEVICES: expected a positive count, got {count}")
    if "jax" not in sys.modules:
        os.environ["JAX_NUM_CPU_DEVICES"] = str(count)
        return
    import jax

    try:
        jax.config.update("jax_num_cpu_devices", count)
    except RuntimeError:
        pass  # the backend is already running (main called in-process): keep its devices
