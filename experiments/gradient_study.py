"""Gradient study: the log-likelihood surface over (γ1, γ2), jax.grad against finite differences
for θ and for scene parameters through the MJX lookahead, and the fitted likelihood's sensitivity
to each scene parameter.

    python experiments/gradient_study.py [--demos D.npz] [--out gradient_study]

Without ``--demos`` a small demonstration set is made by an IRL agent with known θ. Writes
``OUT.json`` and ``OUT.png``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import jax
import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from excavator_jax.agents.modular import irl_policy
from excavator_jax.irl import features, likelihood, scene_likelihood
from excavator_jax.runs import demos as demos_lib
from excavator_jax.sim.env import default_env
from excavator_jax.sim.scenarios import sample_scenarios


@dataclasses.dataclass(frozen=True)
class StudyConfig:
    grid: int = 25
    episodes: int = 8
    eps: float = 1e-4
    scene_eps: float = 1e-7
    r: tuple[float, float] = (0.2, 0.8)
    eta: float = 0.05


def make_study(config: StudyConfig, demos_path: str | None = None):
    env = default_env()

    def run():
        if demos_path:
            recorded = demos_lib.load_demos(demos_path)
        else:
            theta = {"r": np.array(config.r), "gamma": np.array([0.75, 0.95]), "eta": config.eta}
            recorded = demos_lib.collect_demos(
                irl_policy(env, theta),
                sample_scenarios(config.episodes, seed=11),
                0,
                env=env,
                progress=False,
            )
        data = features.features_of_demos(recorded, env)
        loglik = likelihood.make_log_likelihood(data)
        r = jnp.asarray(config.r, jnp.float32)

        def f(g1, g2):
            return loglik({"r": r, "gamma": jnp.stack([g1, g2]), "eta": jnp.float32(config.eta)})

        surface_fn = jax.jit(jax.vmap(jax.vmap(jax.value_and_grad(f, (0, 1)))))
        gs = jnp.linspace(0.05, 0.98, config.grid)
        g1, g2 = jnp.meshgrid(gs, gs, indexing="ij")
        values, (d1, d2) = surface_fn(g1, g2)
        best = np.unravel_index(int(jnp.argmax(values)), values.shape)
        gamma_hat = np.array([float(g1[best]), float(g2[best])])

        out = {
            "surface": {"gamma": np.asarray(gs).tolist(), "loglik": np.asarray(values).tolist()},
            "gamma_best_on_grid": gamma_hat.tolist(),
        }
        with jax.enable_x64(True):
            theta = {
                "r": jnp.asarray(config.r, jnp.float64),
                "gamma": jnp.asarray(gamma_hat),
                "eta": jnp.float64(config.eta),
            }
            ll64 = likelihood.make_log_likelihood(data)
            grad = jax.grad(ll64)(theta)
            fd = {}
            for name in ("gamma", "r"):
                fd[name] = []
                for i in range(2):
                    e = jnp.zeros(2).at[i].set(config.eps)
                    hi = ll64({**theta, name: theta[name] + e})
                    lo = ll64({**theta, name: theta[name] - e})
                    fd[name].append(float((hi - lo) / (2 * config.eps)))
            out["theta_gradient"] = {
                name: {"grad": np.asarray(grad[name]).tolist(), "finite_difference": fd[name]}
                for name in fd
            }
            scene_ll = scene_likelihood.make_scene_log_likelihood(recorded, {**theta}, env=env)
            base = {
                k: jnp.asarray(getattr(recorded.scenarios, k), jnp.float64)
                for k in scene_likelihood.SCENE_PARAMETERS
            }
            scene_grad = jax.grad(scene_ll)(base)
            sensitivity = {}
            for name in scene_likelihood.SCENE_PARAMETERS:
                g = np.asarray(scene_grad[name])
                direction = g / (np.linalg.norm(g) + 1e-30)
                # The temporal distance jumps where a lookahead path grazes an object (the first
                # contact moves to another step): differentiable almost everywhere, so the
                # finite difference uses a step far below the grazing events' spacing.
                hi = scene_ll({**base, name: base[name] + config.scene_eps * direction})
                lo = scene_ll({**base, name: base[name] - config.scene_eps * direction})
                sensitivity[name] = {
                    "grad_norm": float(np.linalg.norm(g)),
                    "directional_grad": float(np.sum(g * direction)),
                    "finite_difference": float((hi - lo) / (2 * config.scene_eps)),
                }
            out["scene_sensitivity"] = sensitivity

        fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 5))
        c = ax.contourf(np.asarray(g1), np.asarray(g2), np.asarray(values), levels=30)
        step = max(1, config.grid // 12)
        ax.quiver(
            np.asarray(g1)[::step, ::step],
            np.asarray(g2)[::step, ::step],
            np.asarray(d1)[::step, ::step],
            np.asarray(d2)[::step, ::step],
            color="w",
        )
        ax.plot(*gamma_hat, "r*", ms=12)
        ax.set_xlabel("γ obstacle avoidance")
        ax.set_ylabel("γ targeted placement")
        ax.set_title("log-likelihood and its gradient")
        fig.colorbar(c, ax=ax)
        names = list(out["scene_sensitivity"])
        bx.barh(names, [out["scene_sensitivity"][n]["grad_norm"] for n in names])
        bx.set_xlabel("|∂ log L / ∂ scene parameter| (per metre, radian or m/s)")
        bx.set_title("sensitivity to the scene (through the MJX lookahead)")
        return out, fig

    return run


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", default=None)
    parser.add_argument("--out", default="gradient_study")
    args = parser.parse_args()
    result, figure = make_study(StudyConfig(), args.demos)()
    with open(args.out + ".json", "w") as f:
        json.dump(result, f, indent=2)
    figure.savefig(args.out + ".png", dpi=110, bbox_inches="tight")
    print(json.dumps({k: v for k, v in result.items() if k != "surface"}, indent=2))
