"""The compilation cache's folder, and relief for a process near its memory-mapping cap."""

import os
import subprocess
import sys

from excavator_jax.core import cache


def test_the_cache_folder_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("EXCAVATOR_JAX_CACHE", str(tmp_path / "c"))
    assert cache.cache_dir() == str(tmp_path / "c")
    monkeypatch.setenv("EXCAVATOR_JAX_CACHE", "off")
    assert cache.cache_dir() is None


_BEFORE_JAX = """
import sys
from excavator_jax.core import cache
folder = cache.enable_compilation_cache()
assert "jax" not in sys.modules
import jax, jax.numpy as jnp
assert jax.config.jax_compilation_cache_dir == folder
assert jax.config.jax_persistent_cache_min_compile_time_secs == 0.0
jax.jit(lambda x: x + 1)(jnp.ones(3)).block_until_ready()
print(folder)
"""


def test_the_cache_turned_on_before_jax_is_imported_keeps_every_program(tmp_path):
    """The command line turns the cache on before any JAX import (through JAX's environment
    variables): the programs still land in the folder, however quick they were to compile."""
    env = dict(os.environ, EXCAVATOR_JAX_CACHE=str(tmp_path / "c"))
    out = subprocess.run(
        [sys.executable, "-c", _BEFORE_JAX], capture_output=True, text=True, env=env
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == str(tmp_path / "c")
    assert any(name.startswith("jit__lambda") for name in os.listdir(tmp_path / "c"))


_RELIEF = """
import jax, jax.numpy as jnp
from excavator_jax.core import cache
f = jax.jit(lambda x: jnp.cumsum(jnp.sin(x)))
f(jnp.ones(7)).block_until_ready()
used, cap = cache.memory_maps()
assert 0 < used < cap
assert not cache.relieve_memory_maps(fraction=1.0)  # far below the cap: nothing dropped
assert f._cache_size() == 1
assert cache.relieve_memory_maps(fraction=(used - 1) / cap)  # "near" it: dropped
assert f._cache_size() == 0
assert abs(float(f(jnp.ones(7))[-1]) - 7 * 0.8414710) < 1e-4
print("ok")
"""


def test_compiled_programs_are_dropped_only_near_the_cap():
    """In a process of its own: dropping compiled programs here would slow the tests after it."""
    if cache.memory_maps() is None:  # no /proc (not Linux): nothing counted, nothing dropped
        assert not cache.relieve_memory_maps(fraction=0.0)
        return
    env = dict(os.environ, EXCAVATOR_JAX_CACHE="off")
    out = subprocess.run([sys.executable, "-c", _RELIEF], capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "ok"
