"""``excavator-jax study``: the paper's claims tested over pipeline seeds, decodings and masks.

For each of ``K`` pipeline seeds the study runs the whole pipeline afresh — its own 70-scenario
paper split, expert demonstrations, NUTS fit, BC grid search and ``bc_features`` network — and
then evaluates every agent on **one common held-out LHS set** (``DIR/heldout.npz``) under every
decoding and every mask variant, with the same random key for episode ``i`` whoever plays it
(common random numbers, so agents compare episode by episode):

* ``irl``: the fitted θ (the posterior mean, as ``irl:fit.json`` gives it);
* ``irl_posterior``: ``posterior_draws`` posterior draws, episode ``i`` acting with draw
  ``i mod posterior_draws``;
* ``irl_prior``: the prior's mean ``r`` and ``γ`` with the fitted ``η``;
* ``irl_target_only`` / ``irl_obstacle_only``: all weight on one module, fitted ``γ`` and ``η``;
* ``irl_path``: ``obstacle_avoidance`` and ``path_placement`` (the dump area's distance along
  the free path, ``irl.path``) fitted to the same demonstrations: the path agent;
* ``irl_dynamic`` (a study on the hydraulic machine, ``--dynamics hydraulic``): the paper's
  modules fitted to the same demonstrations with the lookahead through the machine's dynamics
  (``LookaheadConfig(rollout="dynamic")``), and acting with it;
* ``bc``: the paper's baseline, its grid search on the seed's demonstrations;
* ``bc_features``: the same network (BC's chosen configuration) trained on the IRL agent's
  lookahead features instead of the observation: a lookahead without a learned reward;
* ``expert``: the demonstrator; it does not learn, so it runs once (on the first
  ``expert_episodes`` held-out episodes), not per seed.

With ``human`` (the default) each seed also records the **human-like operator**
(``human.HUMAN``: reaction delay, held joystick, a noisy rover estimate, the
safest-and-farthest detour; behaviour the IRL model does not encode) on the same 40 scenarios,
a second data source, and fits to it the paper's two modules and the added ones
(``study_record.HUMAN_MODULE_SETS``): ``human_irl`` (the paper's two), ``human_irl_added``
(with ``joint_limits``, ``body`` and ``progress``), ``human_irl_added-<module>`` (the added
set without one module: its ablation), ``human_irl_path`` (the path agent) and
``human_irl_added+path_placement`` (the added set with the path module), beside ``human_bc``
(BC, the configuration BC's grid chose on the expert's demonstrations, trained on the
operator's) and ``human`` (the operator
itself, its own sampled decoding, on the first ``expert_episodes``). These play the held-out
set under ``human_masks`` (``no_obstacles``: the rock and the rover are the agent's to avoid).
The agents of every module set are one compiled program too: each is the full module set with
weight 0 on the modules it lacks (``modular.embed_theta``), which is the same ``Q``.

All IRL agents of all seeds are one compiled program (θ is data, each run its own θ), and so
are the mask variants (each run its own mask); BC and ``bc_features`` are one program each,
their weights data. And these, the expert and the operator (their demonstrations too) are
members of one pool program (``policy.SharedProgram``: which member acts is data too; every call
in chunks of one queue size), so the environment compiles once for every agent. The
data-efficiency sweep refits IRL and retrains BC
(with the configuration BC's grid chose on all 40 demonstrations) on the first 5, 10 and 20
demonstrations of the first ``efficiency_seeds`` seeds, and evaluates them under
``efficiency_mask``.

Every stage writes its output under ``DIR/stages`` and ``DIR/seeds/<k>``; a rerun with the same
arguments resumes, and a per-seed number of ``study.json`` is what ``excavator-jax evaluate``
gives on ``DIR/heldout.npz`` with that seed's fit or checkpoint, the recorded decoding, mask and
``eval_seed``. ``study_report`` turns the record into ``study.md``, verdicts and figures.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from typing import Any, NamedTuple

import numpy as np
from tqdm.auto import tqdm

from excavator_jax.agents import bc, expert
from excavator_jax.agents.policy import SharedProgram
from excavator_jax.core import fileio, processes
from excavator_jax.core.compile_budget import CompileBudget
from excavator_jax.core.errors import InputError
from excavator_jax.core.stages import Stages, timed, versions
from excavator_jax.irl import inference
from excavator_jax.irl.features import features_of_demos
from excavator_jax.irl.modules import modules_by_name
from excavator_jax.runs import artefacts, demos, fitting
from excavator_jax.sim.config import MASKS, EnvConfig
from excavator_jax.sim.env import Env, default_env, make_env
from excavator_jax.sim.scenarios import (
    Scenarios,
    load_scenarios,
    paper_split,
    sample_scenarios,
    save_scenarios,
)
from excavator_jax.studies.study import players
from excavator_jax.studies.study import record as study_record
from excavator_jax.studies.study import report as study_report
from excavator_jax.studies.study.human_source import human_pipeline, recorded_demos
from excavator_jax.studies.study.record import (
    AGENTS,
    HUMAN_MODULE_SETS,
    PATH_MODULES,
)
from excavator_jax.studies.study.runs import FIELDS
from excavator_jax.studies.study.thetas import EXPERT_FULL_SET, IRL_AGENTS, study_thetas

__all__ = [
    "AGENTS",
    "EXPERT_FULL_SET",
    "IRL_AGENTS",
    "StudyConfig",
    "run_study",
    "study_thetas",
]


@dataclasses.dataclass(frozen=True)
class StudyConfig:
    """Sizes of the study. ``quick()`` keeps every stage and output at small sizes.

    Attributes:
      seeds: independent pipeline seeds (``seed``, ``seed + 1``, ...).
      episodes: held-out LHS episodes every agent plays.
      expert_episodes: the first held-out episodes the expert plays (its planner costs far
        more per decision than the IRL agent; it is evaluated once, not per seed).
      train_episodes: demonstrations per seed (the first of the paper split's 40).
      styles: expert demonstrator styles.
      chains, warmup, samples: NUTS settings of every fit (η sampled).
      posterior_draws: draws ``irl_posterior`` cycles over.
      bc_grid: BC's grid search per seed: ``quick`` (4 configurations around the paper's
        choice: width 64 or 256, learning rate 1e-3 or 1e-4, depth 3, dropout 0.1) by default,
        for time; ``paper`` (all 81) or ``none`` (the paper's choice alone).
      efficiency_demos: demonstration counts of the data-efficiency sweep.
      efficiency_seeds: how many seeds (the first ones) run the sweep.
      efficiency_mask: the mask variant the sweep is evaluated under.
      human: also the human-like operator as a second data source (see the module doc).
      human_masks: the mask variants its agents are evaluated under (those the study runs).
      chunk_size, slots: evaluation chunks and parallel episodes.
    """

    seeds: int = 5
    episodes: int = 1000
    expert_episodes: int = 200
    train_episodes: int = 40
    styles: int = 3
    chains: int = 4
    warmup: int = 200
    samples: int = 1000
    posterior_draws: int = 32
    bc_grid: str = "quick"
    efficiency_demos: tuple[int, ...] = (5, 10, 20, 40)
    efficiency_seeds: int = 2
    efficiency_mask: str = "no_obstacles"
    human: bool = True
    human_masks: tuple[str, ...] = ("no_obstacles",)
    chunk_size: int = 1024
    slots: int = 256

    @staticmethod
    def quick(seeds: int = 2) -> StudyConfig:
        return StudyConfig(
            seeds=seeds,
            episodes=24,
            expert_episodes=8,
            train_episodes=8,
            styles=2,
            chains=2,
            warmup=100,
            samples=100,
            posterior_draws=4,
            bc_grid="none",
            efficiency_demos=(4, 8),
            efficiency_seeds=1,
            chunk_size=64,
            slots=64,
        )


def _seed_pipeline(
    stages: Stages, out_dir: str, k: int, seed: int, config: StudyConfig, env: Env, shared
):
    """Seed ``k``'s pipeline: split, demonstrations, fit, BC, ``bc_features``, the sweep; the
    demonstrations run as members of the study's ``shared`` program.

    Returns:
      ``{"folder", "fit": record, "posterior": Fit (thinned draws), "path_fit": record (the path
      agent's), "efficiency": {n: (fit, bc)}, "human"}``, and on the hydraulic machine
      ``"dynamic_fit"`` (``DYNAMIC_AGENT``'s: the paper's modules, ``DYNAMIC_LOOKAHEAD``).
    """
    folder = os.path.join(out_dir, "seeds", str(k))
    os.makedirs(folder, exist_ok=True)
    path = lambda name: os.path.join(folder, name)
    if not os.path.exists(path("eval.npz")):
        save_scenarios(path("eval.npz"), paper_split(seed)[1])
    # Sampled (the expert's own decoding), a member of the shared program.
    recorded = recorded_demos(
        path("demos.npz"), expert.EXPERT, seed, config, env, shared, episode_greedy=False
    )
    nuts = dict(
        chains=config.chains,
        warmup=config.warmup,
        samples=config.samples,
        seed=seed,
        sample_eta=True,
        progress=False,
    )

    def fit(name: str, subset: demos.Demos, modules=None, lookahead=None) -> dict:
        if not os.path.exists(path(name)):
            result, record = fitting.fit_demos(
                subset, modules, env=env, lookahead=lookahead, **nuts
            )
            inference.write_fit(path(name), result, record)
        return fileio.read_json(path(name), "study fit")

    record = fit("fit.json", recorded)
    path_record = fit("fit_path.json", recorded, modules_by_name(PATH_MODULES))
    if not os.path.exists(path("bc/grid.json")):
        grid = bc.train_bc_from_demos(
            recorded, path("bc"), grid=config.bc_grid, seed=seed, progress=False
        )
        fileio.write_json(path("bc/grid.json"), grid)
    best = fileio.read_json(path("bc/grid.json"), "study BC grid")["best"]
    chosen = bc.BCConfig(**{f.name: best[f.name] for f in dataclasses.fields(bc.BCConfig)})
    if not os.path.exists(path("bc_features/config.json")):
        dataset = features_of_demos(recorded, env)
        bc.train_bc_features_from_demos(recorded, dataset, path("bc_features"), chosen, False)
    sweep = {}
    for n in config.efficiency_demos if k < config.efficiency_seeds else ():
        if n >= len(recorded):  # all demonstrations: the seed's own fit and BC
            sweep[n] = ("fit.json", "bc")
            continue
        os.makedirs(path("efficiency"), exist_ok=True)
        subset = demos.select_demos(recorded, np.arange(n))
        fit(f"efficiency/fit_{n}.json", subset)
        bc_dir = f"efficiency/bc_{n}"
        if not os.path.exists(path(f"{bc_dir}/config.json")):
            bc.train_bc_from_demos(subset, path(bc_dir), grid="none", base=chosen, progress=False)
        sweep[n] = (f"efficiency/fit_{n}.json", bc_dir)
    posterior = artefacts.fit_from_record(
        record, path=path("fit.json"), draws=config.posterior_draws
    )
    out = {"folder": folder, "fit": record, "posterior": posterior, "efficiency": sweep}
    out["path_fit"] = path_record
    if env.hydraulic:  # the paper's modules through the machine's dynamics: irl_dynamic
        out["dynamic_fit"] = fit("fit_dynamic.json", recorded, lookahead=players.DYNAMIC_LOOKAHEAD)
    if config.human:
        out["human"] = human_pipeline(path, seed, config, env, chosen, nuts, shared)
    return out


class _Study(NamedTuple):
    """What every stage of one study reads: its settings, its stages and its environment."""

    out_dir: str
    config: StudyConfig
    masks: tuple[str, ...]  # the mask variants evaluated
    seed: int  # the first pipeline seed
    eval_seed: int  # the held-out set's
    stages: Stages
    env: Env
    start: float  # ``time.perf_counter()`` when the study began
    bar: tqdm  # one step per stage


def _resolved_config(quick, seeds, episodes, masks, human) -> tuple[StudyConfig, tuple[str, ...]]:
    """``run_study``'s arguments over the default (or quick) configuration, and the masks
    checked; the sweep's and the human source's masks among those evaluated."""
    config = StudyConfig.quick() if quick else StudyConfig()
    if seeds is not None:
        config = dataclasses.replace(config, seeds=int(seeds))
    if episodes is not None:
        config = dataclasses.replace(config, episodes=int(episodes))
    config = dataclasses.replace(config, human=bool(human))
    config = dataclasses.replace(
        config, expert_episodes=min(config.expert_episodes, config.episodes)
    )
    masks = tuple(MASKS if masks is None else masks)
    unknown = [m for m in masks if m not in MASKS]
    if unknown or not masks:
        raise InputError(f"--mask: expected names of {', '.join(MASKS)}, got {list(masks)}")
    if config.efficiency_mask not in masks:
        config = dataclasses.replace(config, efficiency_mask=masks[0])
    human_masks = tuple(m for m in config.human_masks if m in masks) or masks[:1]
    return dataclasses.replace(config, human_masks=human_masks), masks


def _start_study(
    out_dir: str, config: StudyConfig, masks, seed: int, progress: bool, dynamics: str = "servo"
) -> _Study:
    """The study's folder and stages (its arguments stamped, so that a rerun with others starts
    afresh)."""
    procs = processes.current()
    if procs.main:
        os.makedirs(out_dir, exist_ok=True)
        fileio.check_writable(os.path.join(out_dir, "study.json"))
    eval_seed = seed + 10_000
    args = {"seed": seed, "masks": list(masks), "config": dataclasses.asdict(config)}
    # Who plays: a folder of a study with other agents (an earlier library's) starts afresh.
    agents = list(study_record.study_agents(dynamics))
    args["agents"] = {"expert_source": agents, "human_source": HUMAN_MODULE_SETS}
    if dynamics != "servo":  # a servo study's stamp is what it was before the machines were two
        args["dynamics"] = dynamics
    stages = Stages(out_dir, args) if procs.main else None
    procs.barrier("study/stages")  # process 0 has kept, or cleared, the folder's stages
    stages = stages or Stages(out_dir, args, write=False)
    env = default_env() if dynamics == "servo" else make_env(EnvConfig(dynamics=dynamics))
    start = time.perf_counter()
    bar = tqdm(total=config.seeds + 3, desc="study", disable=not progress, unit="stage")
    return _Study(out_dir, config, masks, seed, eval_seed, stages, env, start, bar)


def _heldout_stage(study: _Study) -> Scenarios:
    """The held-out LHS set every agent plays (``DIR/heldout.npz``, seed ``eval_seed``)."""
    procs = processes.current()
    with timed(study.stages, "heldout", study.bar):
        heldout_path = os.path.join(study.out_dir, "heldout.npz")
        if procs.main and not os.path.exists(heldout_path):
            save_scenarios(heldout_path, sample_scenarios(study.config.episodes, study.eval_seed))
        procs.barrier("study/heldout")
        _check_shared(heldout_path)
        return load_scenarios(heldout_path)


def _check_shared(path: str) -> None:
    """Over many processes: ``path``, written by another one, is here too (the study's folder
    is one that every process sees)."""
    procs = processes.current()
    if procs.count > 1 and not os.path.exists(path):
        raise InputError(
            f"{path}: written by another process of the run but not found by process "
            f"{procs.index}: a study over many processes needs its --out folder on a "
            "filesystem that every process sees"
        )


def _seed_stages(study: _Study, shared: SharedProgram) -> list[dict]:
    """Every seed's pipeline (``_seed_pipeline``), one stage each."""
    s, procs = study, processes.current()
    pipeline = lambda k: _seed_pipeline(s.stages, s.out_dir, k, s.seed + k, s.config, s.env, shared)
    pipelines = {}
    # Over many processes each runs its seeds alone (seed k on process k mod N) into the
    # shared folder, then reads the others' from it: what a rerun of a finished seed does.
    for k in range(s.config.seeds):
        if procs.owner(k) == procs.index:
            with processes.alone(), timed(s.stages, f"seed_{k}", s.bar):
                pipelines[k] = pipeline(k)
    procs.barrier("study/seeds")
    for k in range(s.config.seeds):
        if k not in pipelines:
            _check_shared(os.path.join(s.out_dir, "seeds", str(k), "fit.json"))
            with processes.alone():
                pipelines[k] = pipeline(k)
            s.bar.update(1)
    # The seeds' times, from the processes that ran them, for process 0's record.
    times = {name: t for name, t in s.stages.timing.items() if name.startswith("seed_")}
    encode = lambda timing: json.dumps(timing).encode()
    for timing in procs.share(range(procs.count), lambda _: times, encode, json.loads, "times"):
        for name, t in timing.items():
            if procs.owner(int(name.removeprefix("seed_"))) != procs.index:
                s.stages.add_time(name, t)
    return [pipelines[k] for k in range(s.config.seeds)]


def _report_stage(study: _Study, pipelines, outcomes, budget: CompileBudget) -> dict[str, Any]:
    """``study.json`` (the record, its timings and verdicts), ``episodes.npz`` (every run's
    outcomes by ``agent/decoding/k/mask/field``) and the report."""
    out_dir = study.out_dir
    with timed(study.stages, "report", study.bar):
        record = study_record.study_record(
            study.config,
            study.masks,
            study.seed,
            study.eval_seed,
            pipelines,
            outcomes,
            study.env.config.dynamics,
        )
        this_run = round(time.perf_counter() - study.start, 3)
        record["timing_s"] = dict(study.stages.timing, this_run=this_run)
        record["compile"] = budget.as_dict()  # this run's, up to its report
        record["versions"] = versions()
        record.update(processes.processes_record())
        if not processes.current().main:  # process 0 writes the outputs
            return record
        with fileio.atomic_open(os.path.join(out_dir, "episodes.npz")) as f:
            np.savez(
                f,
                **{
                    "/".join(map(str, key)) + "/" + field: np.asarray(v[field])
                    for key, v in outcomes.items()
                    for field in FIELDS
                },
            )
        record["verdicts"] = study_report.write_report(out_dir, record)
        fileio.write_json(os.path.join(out_dir, "study.json"), record)
    return record


def run_study(
    out_dir: str = "study",
    *,
    quick: bool = False,
    seeds: int | None = None,
    seed: int = 0,
    episodes: int | None = None,
    masks: tuple[str, ...] | None = None,
    progress: bool = True,
    human: bool = True,
    dynamics: str = "servo",
) -> dict[str, Any]:
    """Run the study into ``out_dir``; returns the ``study.json`` record (see the module doc).

    Args:
      out_dir: the output folder (``study.json``, ``study.md``, figures, ``heldout.npz``,
        ``seeds/<k>/``, ``stages/``).
      quick: small sizes (``StudyConfig.quick``), every stage and output.
      seeds: pipeline seeds (5; 2 with ``quick``).
      seed: the first pipeline seed; seed ``k`` is ``seed + k``; the held-out set's seed
        (``eval_seed``) is ``seed + 10_000``.
      episodes: held-out episodes (1,000; 24 with ``quick``).
      masks: the mask variants to evaluate (every one of ``MASKS`` by default).
      progress: a progress bar over the stages.
      human: the human-like operator as a second data source (``StudyConfig.human``).
      dynamics: the machine every stage runs on (``EnvConfig.dynamics``; ``protocol.dynamics``
        of ``study.json``). On ``"hydraulic"`` the agents add ``irl_dynamic``
        (``DYNAMIC_AGENT``: the paper's modules fitted, and acting, with the lookahead through
        the machine's dynamics), beside the others' kinematic lookahead.
    """
    config, masks = _resolved_config(quick, seeds, episodes, masks, human)
    with CompileBudget() as budget:
        study = _start_study(out_dir, config, masks, seed, progress, dynamics)
        heldout = _heldout_stage(study)
        shared = players.shared_program(study.env, config)
        pipelines = _seed_stages(study, shared)
        outcomes = players.evaluate_stage(study, pipelines, heldout, shared.join)
        record = _report_stage(study, pipelines, outcomes, budget)
    study.bar.close()
    return record
