"""The lookahead's cost per state against the batch it runs in, on the hydraulic machine.

An episode pool runs every agent's lookahead over its live slots (256 by default). This times
``features.lookahead`` vmapped over batches of ``--batches`` states (copies of 8 LHS episodes'
first states), kinematic and dynamic, and prints microseconds per state (the median of 5 calls
after a first, compiling one). Run it under ``taskset -c 0`` to see one core's figures.

    python -m experiments.lookahead_width [--batches 64,256,1024,4096]
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from excavator_jax.irl.features import LookaheadConfig, lookahead
from excavator_jax.sim.config import EnvConfig
from excavator_jax.sim.env import make_env
from excavator_jax.sim.scenarios import sample_scenarios


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", default="64,256,1024,4096")
    args = parser.parse_args(argv)
    env = make_env(EnvConfig(dynamics="hydraulic"))
    scenarios = sample_scenarios(8, seed=1)
    first = jax.jit(jax.vmap(env.reset))(scenarios)
    record = {}
    for rollout in ("kinematic", "dynamic"):
        config = LookaheadConfig(rollout=rollout)

        @jax.jit
        def features(t, scenario, arm, config=config):
            one = lambda tt, s, a: lookahead(env, a.qpos, s, tt, config, arm=a)
            return jax.vmap(one)(t, scenario, arm)

        record[rollout] = {}
        for batch in map(int, args.batches.split(",")):
            rows = np.arange(batch) % 8
            arm = jax.tree.map(lambda x, r=rows: jnp.asarray(np.asarray(x)[r]), first.data)
            scenario = jax.tree.map(lambda x, r=rows: jnp.asarray(np.asarray(x)[r]), scenarios)
            t = jnp.zeros(batch, jnp.int32)
            jax.block_until_ready(features(t, scenario, arm))
            seconds = []
            for _ in range(5):
                start = time.perf_counter()
                jax.block_until_ready(features(t, scenario, arm))
                seconds.append(time.perf_counter() - start)
            record[rollout][batch] = 1e6 * float(np.median(seconds)) / batch
    print(json.dumps({"us_per_state": record}, indent=2))
    return record


if __name__ == "__main__":
    main()
