"""NUTS over chains with BlackJAX: a per-chain warm-up, then a scan of NUTS steps.

Every chain is independent (its own start, its own tuning), which is what R-hat assumes, and a
chain stuck in a bad region cannot spoil the others' tuning. Two warm-ups (:data:`ADAPTATIONS`):

* ``"laplace"`` (default): from its start, the chain climbs to its nearest mode by L-BFGS
  (``optax.lbfgs``, ``mode_steps`` iterations); the inverse Hessian there (the Laplace
  approximation) is its first inverse mass matrix. ``warmup`` NUTS iterations then adapt the
  step size by dual averaging (a quarter of them), estimate the covariance of the draws with that
  metric (half; shrunk towards the Laplace one), and adapt the step size again with the new
  metric (the rest). Starting at a mode with a metric of the posterior's shape, the warm-up needs
  a couple of hundred cheap iterations instead of Stan's 500 from scratch, whose first windows
  run long trajectories with an identity metric: on the fit of 40 expert demonstrations, about
  5,000 leapfrog steps for 4 chains against about 19,000 for NumPyro's windows of 200 iterations
  from the same starts;
* ``"window"``: BlackJAX's Stan-style ``window_adaptation`` from the start itself.

The mass matrix is dense by default (``dense_mass``): the posterior's parameters are correlated.
The integrator is leapfrog by default (:data:`INTEGRATORS`).

Sampling is a loop of ``nuts.step`` per chain, the chains run by ``lax.map`` (default),
``vmap``, or split over the host's devices (``"devices"``: one share of the chains per device by
``shard_map``), in a few equal blocks (one compiled function, called repeatedly) so a progress bar
can advance between them. Both programs are compiled ahead of time (``lower().compile()``, the
``compile`` timing) by :func:`build_sampler`; the log-density may take a ``data`` argument that
is traced, so that one compiled sampler serves every data set of the same shape. The Laplace
warm-up's length and a block's draws are traced counts too, within a capacity
(:func:`length_capacity`): fits of up to 1,024 warm-up iterations and draws per block run one
pair of programs per log-density and shapes, with the keys (and so the draws) a loop of exactly
that length would use.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import blackjax
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec
from tqdm.auto import tqdm

from excavator_jax.irl.inference.posterior import Position
from excavator_jax.irl.inference.settings import INTEGRATORS, NUTSConfig
from excavator_jax.irl.inference.warmup import laplace_warmup, window_warmup

__all__ = [
    "NUTSTrace",
    "Sampler",
    "build_sampler",
    "length_capacity",
    "run_nuts",
    "run_sampler",
]


class NUTSTrace(NamedTuple):
    """Draws and per-draw statistics of :func:`run_nuts`.

    Attributes:
      position: Unconstrained positions, pytree of ``(chains, samples, ...)``.
      logdensity: ``(chains, samples)`` log-density of each draw.
      is_divergent: ``(chains, samples)`` bool.
      acceptance_rate: ``(chains, samples)`` float, mean Metropolis acceptance of the trajectory.
      num_integration_steps: ``(chains, samples)`` int, integrator steps (each
        ``gradients_per_step`` gradient evaluations).
      tree_depth: ``(chains, samples)`` int, trajectory doublings.
      energy: ``(chains, samples)`` Hamiltonian of each draw.
      step_size: ``(chains,)`` adapted step size.
      inverse_mass_matrix: ``(chains, D, D)`` (dense) or ``(chains, D)`` adapted metric.
      warmup_steps: ``(chains,)`` integrator steps of the warm-up's NUTS iterations.
      gradients_per_step: gradient evaluations per integrator step (1 for leapfrog).
      timing: ``{"compile", "warmup", "draws", "sampling"}`` seconds (``sampling`` is warm-up
        plus draws).
    """

    position: Position
    logdensity: np.ndarray
    is_divergent: np.ndarray
    acceptance_rate: np.ndarray
    num_integration_steps: np.ndarray
    tree_depth: np.ndarray
    energy: np.ndarray
    step_size: np.ndarray
    inverse_mass_matrix: np.ndarray
    warmup_steps: np.ndarray
    timing: dict[str, float]
    gradients_per_step: int = 1


class _Draw(NamedTuple):
    """One NUTS draw of one chain, as the sampling loop records it (the first fields of
    :class:`NUTSTrace`, without the chain and draw axes)."""

    position: Position
    logdensity: jax.Array
    is_divergent: jax.Array
    acceptance_rate: jax.Array
    num_integration_steps: jax.Array
    tree_depth: jax.Array
    energy: jax.Array


class Sampler(NamedTuple):
    """Compiled warm-up and sampling programs of :func:`build_sampler`.

    Attributes:
      warmup: ``(keys (C,), positions (C, ...), data) -> (states, parameters, warmup_steps)``.
      sample: ``(keys (C,), states, parameters, data) -> (states, draws)``, one block (draws on
        the host, ``(C, block_size, ...)``).
      samples: draws kept per chain.
      blocks: number of sampling blocks; each is ``block_size`` draws.
      block_size: draws per block.
      compile_s: seconds spent compiling both.
      gradients_per_step: gradient evaluations per integrator step.
    """

    warmup: Any
    sample: Any
    samples: int
    blocks: int
    block_size: int
    compile_s: float
    gradients_per_step: int = 1


def _over_chains(fn: Callable, chain_method: str, chains: int) -> Callable:
    """``g(chain_args, data)``: ``fn(*args, data)`` for every chain (leading axis of ``args``)."""

    def mapped(args, data):
        return jax.lax.map(lambda a: fn(*a, data), args)

    if chain_method == "vmap":
        return lambda args, data: jax.vmap(lambda *a: fn(*a, data))(*args)
    if chain_method == "devices":
        count = _device_share(chains)
        if count > 1:
            mesh = Mesh(np.asarray(jax.local_devices()[:count]), ("chains",))
            return jax.shard_map(
                mapped,
                mesh=mesh,
                in_specs=(PartitionSpec("chains"), PartitionSpec()),
                out_specs=PartitionSpec("chains"),
                check_vma=False,
            )
    return mapped


def _device_share(chains: int) -> int:
    """The largest number of this process's devices (``jax.local_device_count()``) that divides
    ``chains``."""
    return max(d for d in range(1, jax.local_device_count() + 1) if chains % d == 0)


#: The smallest loop capacity: warm-ups and sampling blocks up to this length share a program.
MIN_CAPACITY = 1024


def length_capacity(n: int) -> int:
    """The loop capacity of ``n`` warm-up iterations or draws: ``MIN_CAPACITY``, or the next
    power of two above it.

    The programs take the count itself as traced data, so runs whose counts share a capacity
    share their compiled programs (and draw with the same keys as a loop of exactly ``n``). A
    capacity costs its keys and, for sampling, its rows of zeros: a few kilobytes per chain.
    """
    return max(MIN_CAPACITY, 1 << (int(n) - 1).bit_length())


class _Options(NamedTuple):
    """The settings a compiled warm-up depends on (hashable: a static argument). ``warmup`` is
    the loop's capacity (``length_capacity``) for the Laplace warm-up, the length itself for
    the window adaptation."""

    warmup: int
    chain_method: str
    adaptation: str
    mode_steps: int
    dense_mass: bool
    target_acceptance: float
    integrator: str


@functools.partial(jax.jit, static_argnames=("logdensity_fn", "options"))
def _warmup_program(keys, positions, data, num_steps, *, logdensity_fn, options: _Options):
    def one(key, position, data_and_steps):
        data, num_steps = data_and_steps
        logdensity = lambda p: logdensity_fn(p, data)
        integrator = INTEGRATORS[options.integrator][0]
        if options.adaptation == "laplace":
            fn = laplace_warmup(
                logdensity,
                options.warmup,
                options.mode_steps,
                options.dense_mass,
                options.target_acceptance,
                integrator,
            )
        else:
            fn = window_warmup(
                logdensity,
                options.warmup,
                options.dense_mass,
                options.target_acceptance,
                integrator,
            )
        return fn(key, position, num_steps)

    over_chains = _over_chains(one, options.chain_method, keys.shape[0])
    return over_chains((keys, positions), (data, num_steps))


@functools.partial(
    jax.jit, static_argnames=("logdensity_fn", "integrator", "chain_method", "capacity")
)
def _sample_program(
    keys, states, parameters, data, count, *, logdensity_fn, integrator, chain_method, capacity
):
    # Only the settings sampling reads are static: fits that differ in their warm-up alone
    # (its length, its adaptation, the mode search) share this program, and so do blocks of
    # ``count`` draws of one capacity (rows from ``count`` on are zeros).
    def one(key, state, parameters, data_and_count):
        data, count = data_and_count
        kernel = blackjax.nuts(
            lambda p: logdensity_fn(p, data),
            **parameters,
            integrator=INTEGRATORS[integrator][0],
        )

        def draw(state, key):
            state, info = kernel.step(key, state)
            return state, _Draw(
                position=state.position,
                logdensity=state.logdensity,
                is_divergent=info.is_divergent,
                acceptance_rate=info.acceptance_rate,
                num_integration_steps=info.num_integration_steps,
                tree_depth=info.num_trajectory_expansions,
                energy=info.energy,
            )

        step_keys = jax.random.split(key, capacity)
        rows = jax.eval_shape(draw, state, step_keys[0])[1]
        empty = jax.tree.map(lambda x: jnp.zeros((capacity, *x.shape), x.dtype), rows)

        def body(i, carry):
            state, out = carry
            state, row = draw(state, step_keys[i])
            return state, jax.tree.map(lambda buffer, x: buffer.at[i].set(x), out, row)

        return jax.lax.fori_loop(0, count, body, (state, empty))

    chains = keys.shape[0]
    return _over_chains(one, chain_method, chains)((keys, states, parameters), (data, count))


def build_sampler(
    logdensity_fn: Callable,
    initial_positions: Position,
    data: Any = (),
    config: NUTSConfig | None = None,
    **settings,
) -> Sampler:
    """Compiles the warm-up and one sampling block for positions and data of these shapes.

    The programs are jitted with ``logdensity_fn`` and the settings as static arguments, so a
    second sampler of an equal (``==``) log-density, the same settings and the same shapes
    reuses them without compiling (``inference.LogPosterior`` is such a log-density); warm-up
    lengths (``"laplace"``) and block sizes count as the same setting within one
    :func:`length_capacity`.

    Args:
      logdensity_fn: ``f(position, data) -> ()``, pure and hashable.
      initial_positions: Pytree with a leading chains axis ``(C, ...)`` (shapes are what counts).
      data: Pytree passed to ``logdensity_fn`` as a traced argument (``()`` for none).
      config: the sampler's settings (``NUTSConfig()`` if None).
      **settings: fields of :class:`NUTSConfig` to change in ``config`` (``warmup=100``, ...).

    Returns:
      A :class:`Sampler`.
    """
    config = (config or NUTSConfig()).replace(**settings)
    warmup, samples, blocks = config.warmup, config.samples, config.blocks
    options = _Options(
        length_capacity(warmup) if config.adaptation == "laplace" else int(warmup),
        config.chain_method,
        config.adaptation,
        int(config.mode_steps),
        bool(config.dense_mass),
        float(config.target_acceptance),
        config.integrator,
    )
    chains = jax.tree.leaves(initial_positions)[0].shape[0]
    blocks = max(1, min(blocks, samples))
    block_size = -(-samples // blocks)
    keys = jax.random.split(jax.random.key(0), chains)
    warmup_count, block_count = np.int32(warmup), np.int32(block_size)
    t0 = time.perf_counter()
    warmup_compiled = _warmup_program.lower(
        keys, initial_positions, data, warmup_count, logdensity_fn=logdensity_fn, options=options
    ).compile()
    state_shapes, param_shapes, _ = warmup_compiled.out_info  # no second trace
    sample_compiled = _sample_program.lower(
        keys,
        state_shapes,
        param_shapes,
        data,
        block_count,
        logdensity_fn=logdensity_fn,
        integrator=config.integrator,
        chain_method=config.chain_method,
        capacity=length_capacity(block_size),
    ).compile()

    def run_warmup(keys, positions, data):
        return warmup_compiled(keys, positions, data, warmup_count)

    def run_block(keys, states, parameters, data):
        states, rows = sample_compiled(keys, states, parameters, data, block_count)
        return states, jax.tree.map(lambda x: np.asarray(x)[:, :block_size], rows)

    return Sampler(
        run_warmup,
        run_block,
        samples,
        blocks,
        block_size,
        time.perf_counter() - t0,
        INTEGRATORS[config.integrator][1],
    )


def run_sampler(
    sampler: Sampler,
    key: jax.Array,
    initial_positions: Position,
    data: Any = (),
    *,
    progress: bool = False,
) -> NUTSTrace:
    """Runs a compiled :class:`Sampler` from ``initial_positions`` on ``data``.

    Returns:
      A :class:`NUTSTrace` (its ``timing["compile"]`` is the sampler's compile time).
    """
    chains = jax.tree.leaves(initial_positions)[0].shape[0]
    key_warm, key_sample = jax.random.split(key)
    bar = tqdm(total=1 + sampler.blocks, desc="NUTS", disable=not progress, leave=False)
    t1 = time.perf_counter()
    bar.set_postfix_str("warmup")
    warm_keys = jax.random.split(key_warm, chains)
    states, parameters, warmup_steps = jax.block_until_ready(
        sampler.warmup(warm_keys, initial_positions, data)
    )
    t_warmup = time.perf_counter() - t1
    bar.update(1)
    draws = []
    for i, block_key in enumerate(jax.random.split(key_sample, sampler.blocks)):
        bar.set_postfix_str(f"sampling {i + 1}/{sampler.blocks}")
        keys = jax.random.split(block_key, chains)
        states, block = sampler.sample(keys, states, parameters, data)
        draws.append(jax.block_until_ready(block))
        bar.update(1)
    t_sampling = time.perf_counter() - t1
    bar.close()

    def cat(*xs):
        return np.concatenate([np.asarray(x) for x in xs], axis=1)[:, : sampler.samples]

    drawn = jax.tree.map(cat, *draws)  # a _Draw of (chains, samples, ...) leaves
    return NUTSTrace(
        **drawn._asdict(),
        step_size=np.asarray(parameters["step_size"]),
        inverse_mass_matrix=np.asarray(parameters["inverse_mass_matrix"]),
        warmup_steps=np.asarray(warmup_steps),
        timing={
            "compile": sampler.compile_s,
            "warmup": t_warmup,
            "draws": t_sampling - t_warmup,
            "sampling": t_sampling,
        },
        gradients_per_step=sampler.gradients_per_step,
    )


def run_nuts(
    logdensity_fn: Callable[[Position], jax.Array],
    key: jax.Array,
    initial_positions: Position,
    config: NUTSConfig | None = None,
    *,
    progress: bool = False,
    **settings,
) -> NUTSTrace:
    """Warm-up and NUTS sampling of any log-density of one position, over chains.

    This is the sampler behind :func:`fit_nuts`, usable on its own (e.g. on the prior alone):
    :func:`build_sampler` then :func:`run_sampler`, ``config`` and ``settings`` as there;
    ``logdensity_fn`` takes the position only.

    Returns:
      A :class:`NUTSTrace`.
    """
    sampler = build_sampler(_WithoutData(logdensity_fn), initial_positions, (), config, **settings)
    return run_sampler(sampler, key, initial_positions, progress=progress)


@dataclasses.dataclass(frozen=True)
class _WithoutData:
    """``f(position, data)`` of a log-density of the position alone (equal when ``fn`` is)."""

    fn: Callable

    def __call__(self, position, data):
        del data
        return self.fn(position)
