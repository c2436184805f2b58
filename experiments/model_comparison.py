"""Model comparison: the paper's 2 modules against 3-, 4- and 5-module rewards, on the same data.

Every model is fitted (NUTS, η sampled, as ``reproduce`` fits) to the human-like operator's
demonstrations of the paper's 40 training scenarios (``paper_split(0)``, 3 styles, seed 0) and
scored on the same operators' demonstrations of the 30 evaluation scenarios, which no fit sees:

* ``heldout_lppd``: the log pointwise predictive density of the held-out decisions,
  ``sum_t log mean_s pi(a_t | s_t, theta_s)`` over the posterior draws ``s`` (and per decision);
* ``heldout_joint``: ``log mean_s exp(log L(theta_s))`` of the 30 episodes as a whole
  (``likelihood.make_log_likelihood``), and ``log L`` at the posterior mean;
* ``psis_loo``: ArviZ's PSIS-LOO of the training decisions when ArviZ is installed (it is not a
  dependency; ``null`` otherwise);
* the posterior of each weight: mean, 90 % interval, and its correlations with every other
  parameter (r, γ, η): how well the data pin each added module down.

Module sets are names of ``modules.available_modules()``; ``--spatial-steps 8,2`` fits each set
once per lookahead step of the spatial distances (8, the library's default, is the end of the
lookahead).

Run from the repository root::

    python -m experiments.model_comparison [--spatial-steps 8,2] [--sets paper,path] \
        [--json out.json] [--cache DIR]
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

import excavator_jax as ex
from excavator_jax.irl import likelihood
from excavator_jax.irl.features import LookaheadConfig, features_of_demos
from excavator_jax.irl.modules import modules_by_name
from excavator_jax.irl.path import PathConfig
from experiments.human_bar import BarConfig, cached_demos, fit, load

PAPER = "obstacle_avoidance,targeted_placement"

#: The module sets compared, by name: the paper's two, each added module alone, two pairs, the
#: three added modules (joint_limits, body, progress) together; the path agent's two
#: (``path_placement`` in place of the straight-line target), the paper's two with
#: ``path_placement``, and every module.
MODULE_SETS: dict[str, str] = {
    "paper": PAPER,
    "+joint_limits": PAPER + ",joint_limits",
    "+body": PAPER + ",body",
    "+progress": PAPER + ",progress",
    "+truck_clearance": PAPER + ",truck_clearance",
    "+joint_limits+progress": PAPER + ",joint_limits,progress",
    "+body+progress": PAPER + ",body,progress",
    "+joint_limits+body+progress": PAPER + ",joint_limits,body,progress",
    "path": "obstacle_avoidance,path_placement",
    "+path_placement": PAPER + ",path_placement",
    "+joint_limits+body+progress+path_placement": PAPER
    + ",joint_limits,body,progress,path_placement",
}


@dataclasses.dataclass(frozen=True)
class ComparisonConfig:
    """What to fit and score."""

    styles: int = 3
    seed: int = 0
    spatial_steps: tuple[int, ...] = (8,)
    sets: tuple[str, ...] = tuple(MODULE_SETS)
    chains: int = 4
    warmup: int = 500
    samples: int = 1000


def pointwise_log_prob(design, draws: dict) -> np.ndarray:
    """``(S, M)`` ``log pi(a_t | s_t, theta_s)`` of every decision under every draw."""

    def one(theta):
        logp = likelihood.log_policy(theta, design)  # (M, A)
        return jnp.sum(jnp.where(design.actions_onehot.T > 0, logp, 0.0), -1)

    return np.asarray(jax.lax.map(one, draws, batch_size=256))


def log_mean_exp(x: np.ndarray, axis: int = 0) -> np.ndarray:
    m = np.max(x, axis=axis, keepdims=True)
    return np.squeeze(m, axis) + np.log(np.mean(np.exp(x - m), axis=axis))


def flat_draws(result) -> dict:
    """Draws of r, γ (``(S, N)``) and η (``(S,)``), chains concatenated, float32."""
    out = {
        k: np.asarray(result.samples[k]).reshape((-1,) + result.samples[k].shape[2:])
        for k in ("r", "gamma")
    }
    out["eta"] = np.asarray(result.samples["eta"]).reshape(-1)
    return {k: jnp.asarray(v, jnp.float32) for k, v in out.items()}


def posterior_table(draws: dict, modules) -> dict:
    """Per module: mean and 90 % interval of r and γ, and the correlation matrix of all of them."""
    names = [f"r[{m.name}]" for m in modules] + [f"gamma[{m.name}]" for m in modules] + ["eta"]
    columns = np.concatenate(
        [np.asarray(draws["r"]), np.asarray(draws["gamma"]), np.asarray(draws["eta"])[:, None]], 1
    )
    corr = np.corrcoef(columns.T)
    table = {}
    for i, m in enumerate(modules):
        row = {}
        for kind, j in (("r", i), ("gamma", len(modules) + i)):
            x = columns[:, j]
            others = np.abs(np.delete(corr[j], j))
            row[kind] = {
                "mean": float(x.mean()),
                "q05": float(np.quantile(x, 0.05)),
                "q95": float(np.quantile(x, 0.95)),
                "max_abs_corr": float(others.max()),
                "most_correlated_with": names[
                    int(np.delete(np.arange(len(names)), j)[others.argmax()])
                ],
            }
        table[m.name] = row
    return {"modules": table, "names": names, "correlation": np.round(corr, 3).tolist()}


def psis_loo(pointwise: np.ndarray, chains: int, eta: np.ndarray):
    """ArviZ's PSIS-LOO of ``(S, M)`` pointwise log-likelihoods (the draws' ``eta`` ``(S,)``
    stands for the posterior group ArviZ asks for), or None without ArviZ."""
    if importlib.util.find_spec("arviz") is None:
        return None
    import arviz

    data = arviz.from_dict(
        posterior={"eta": np.asarray(eta).reshape(chains, -1)},
        log_likelihood={"a": pointwise.reshape(chains, -1, pointwise.shape[1])},
    )
    loo = arviz.loo(data)
    return {"elpd_loo": float(loo.elpd_loo), "se": float(loo.se), "p_loo": float(loo.p_loo)}


def make_run(config: ComparisonConfig, cache: str | None = None):
    """``run() -> dict``: every module set's fit and held-out scores."""
    bar = BarConfig(
        styles=config.styles,
        seed=config.seed,
        chains=config.chains,
        warmup=config.warmup,
        samples=config.samples,
    )

    def run() -> dict:
        env = ex.make_env()
        train, test = ex.paper_split(0)
        demos_train = cached_demos(
            "human", env, train, config.seed, config.styles, cache, "train40"
        )
        # The same operators (styles drawn from the same seed) on the 30 evaluation scenarios.
        demos_test = cached_demos("human", env, test, config.seed, config.styles, cache, "eval30")
        out = {"config": dataclasses.asdict(config), "load_start": load(), "models": {}}
        out["demos"] = {
            "train_decisions": int(demos_train.lengths.sum()),
            "heldout_decisions": int(demos_test.lengths.sum()),
            "train_success": float(demos_train.success.mean()),
            "heldout_success": float(demos_test.success.mean()),
        }
        for step in config.spatial_steps:
            lookahead = LookaheadConfig(spatial_step=None if step == 8 else step)
            mjx = dataclasses.replace(lookahead, kinematics="mjx")
            # The path distances too (irl.path): some sets read them.
            heldout = features_of_demos(demos_test, env, mjx, PathConfig())
            train_features = features_of_demos(demos_train, env, mjx, PathConfig())
            for label in config.sets:
                names = MODULE_SETS[label]
                modules = modules_by_name(names)
                t0 = time.perf_counter()
                result, record = fit(demos_train, modules, bar, env, lookahead)
                fit_s = time.perf_counter() - t0
                draws = flat_draws(result)
                design = likelihood.design_tensor(heldout, modules)
                pointwise = pointwise_log_prob(design, draws)  # (S, M)
                total = likelihood.make_log_likelihood(heldout, modules)
                joint = np.asarray(jax.lax.map(jax.jit(total), draws, batch_size=256))
                at_mean = float(
                    total({k: jnp.asarray(v, jnp.float32) for k, v in result.theta.items()})
                )
                train_design = likelihood.design_tensor(train_features, modules)
                lppd = float(np.sum(log_mean_exp(pointwise)))
                row = {
                    "modules": names.split(","),
                    "spatial_step": step,
                    "heldout_lppd": lppd,
                    "heldout_lppd_per_decision": lppd / pointwise.shape[1],
                    "heldout_joint": float(log_mean_exp(joint)),
                    "heldout_loglik_at_mean": at_mean,
                    "psis_loo_train": psis_loo(
                        pointwise_log_prob(train_design, draws), config.chains, draws["eta"]
                    ),
                    "diagnostics": {
                        k: record["diagnostics"][k]
                        for k in ("rhat_max", "ess_bulk_min", "divergences")
                    },
                    "params": record["params"],
                    "posterior": posterior_table(draws, modules),
                    "fit_s": fit_s,
                }
                out["models"][f"{label}@{step}"] = row
                print(
                    f"{label}@{step}: held-out lppd {lppd:.1f} ({row['heldout_lppd_per_decision']:.4f}"
                    f"/decision), joint {row['heldout_joint']:.1f}, R-hat {row['diagnostics']['rhat_max']:.3f}",
                    flush=True,
                )
        out["load_end"] = load()
        return out

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--spatial-steps",
        type=lambda text: tuple(int(k) for k in text.split(",")),
        default=ComparisonConfig.spatial_steps,
        help="lookahead steps of the spatial distances, e.g. 8,2 (8: the end of the lookahead)",
    )
    parser.add_argument(
        "--sets",
        type=lambda text: tuple(text.split(",")),
        default=ComparisonConfig.sets,
        help=f"labels of the module sets to fit, comma-separated, of: {', '.join(MODULE_SETS)}",
    )
    parser.add_argument("--cache", default=None, help="folder to keep the demonstrations in")
    parser.add_argument("--json", default=None, help="write the figures to this file")
    args = parser.parse_args()
    unknown = [label for label in args.sets if label not in MODULE_SETS]
    if unknown:
        parser.error(f"--sets: unknown label {unknown[0]!r}; known: {', '.join(MODULE_SETS)}")
    config = ComparisonConfig(spatial_steps=args.spatial_steps, sets=args.sets)
    out = make_run(config, args.cache)()
    text = json.dumps(out, indent=2)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text + "\n")
    else:
        print(text)


if __name__ == "__main__":
    main()
