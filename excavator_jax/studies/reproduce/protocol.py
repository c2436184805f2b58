"""The paper's protocol end to end, and more: ``excavator-jax reproduce``.

Stages (each shown with a progress bar and timed):

1. scenarios: the paper's 70 LHS episodes (40 train, 30 eval) and further LHS episodes;
2. expert demonstrations on the 40 training scenarios, from several demonstrator styles;
3. the modular-IRL posterior by NUTS, η sampled with r and γ (trace plot like the paper's
   Figure 2);
4. the BC grid search (the paper's 81 configurations) and the chosen model;
5. evaluation of the IRL agent (and its target-only ablation), BC and the expert on the 30 eval
   episodes and the further LHS episodes (the expert on a subset), under both decodings: one
   call per agent family, every agent (and the expert's demonstrations) a member of one
   compiled program (``policy.SharedProgram``). Stages 3 to 5 share two threads: a family's
   evaluation runs on the first thread free once what it needs exists (the expert's needs
   nothing more, the IRL agents' the fit, BC's its grid), so stage times add up to more than
   the total;
6. ``results.json`` and ``report.md`` with figures.

Every stage writes its output into ``DIR/stages``; a rerun with the same arguments continues from
the finished stages (so a killed run resumes), and its results equal an uninterrupted run's.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import json
import os
import time
from typing import Any, NamedTuple

import numpy as np
from tqdm.auto import tqdm

from excavator_jax.agents import bc, expert, modular
from excavator_jax.agents.policy import DECODINGS, SharedProgram
from excavator_jax.core import fileio
from excavator_jax.core.cache import relieve_memory_maps
from excavator_jax.core.compile_budget import CompileBudget
from excavator_jax.core.stages import Stages, timed, versions
from excavator_jax.irl import inference
from excavator_jax.irl.modules import default_modules, modules_by_name
from excavator_jax.runs import artefacts, fitting
from excavator_jax.runs import demos as demos_lib
from excavator_jax.sim.config import EnvConfig
from excavator_jax.sim.env import Env, default_env, make_env
from excavator_jax.sim.scenarios import (
    Scenarios,
    load_scenarios,
    paper_split,
    sample_scenarios,
    save_scenarios,
)
from excavator_jax.studies.reproduce.blocks import Block, evaluate_family, family_chunk
from excavator_jax.studies.reproduce.report import report_markdown, write_figures


@dataclasses.dataclass(frozen=True)
class ReproduceConfig:
    """Counts of the protocol. ``quick()`` keeps every stage and output at smaller sizes.

    Every agent runs under both decodings, so the further LHS set is 2,000 episodes (a 95 %
    interval of about ±2 points on a success rate); ``excavator-jax study`` is the instrument
    for the paper's claims (seeds, masks, ablations, paired tests on 1,000 shared episodes).
    """

    lhs_episodes: int = 2_000
    expert_lhs_episodes: int = 500
    styles: int = 3
    chains: int = 4
    warmup: int = 200  # after each chain's mode search (inference.fit_nuts' default)
    samples: int = 1_000
    bc_grid: str = "paper"
    chunk_size: int = 1024
    slots: int = 256

    @staticmethod
    def quick() -> ReproduceConfig:
        return ReproduceConfig(
            lhs_episodes=64,
            expert_lhs_episodes=16,
            styles=2,
            chains=2,
            warmup=200,
            samples=200,
            bc_grid="quick",
            chunk_size=64,
            slots=64,
        )


def _shared_program(env, modules, config: ReproduceConfig) -> SharedProgram:
    """Every agent of the protocol as a member of one compiled pool program: the expert, the
    IRL agent (a template θ of equal weights stands for its shapes) and BC (an untrained network
    of each shape its grid may choose: the program exists before the demonstrations). The
    environment's reset and step, most of a pool's compilation, compile once for all."""
    return SharedProgram(
        [
            expert.expert_policy(env),
            modular.irl_template(env, modules),
            *[bc.bc_template(w, d, placeholder=True) for w, d in bc.grid_shapes(config.bc_grid)],
        ]
    )


class _Run(NamedTuple):
    """What every stage of one run reads: its arguments, its stages and its environment."""

    out_dir: str
    config: ReproduceConfig
    modules: tuple  # the IRL reward's modules
    quick: bool
    seed: int
    mask: str | None  # the evaluations' (``EnvConfig.mask`` when None)
    progress: bool
    stages: Stages
    env: Env
    start: float  # ``time.perf_counter()`` when the run began
    bar: tqdm  # one step per stage


class _EpisodeSets(NamedTuple):
    """The scenarios: the paper split's 40 training and 30 evaluation LHS episodes, and the
    further LHS episodes."""

    train: Scenarios
    test: Scenarios
    lhs: Scenarios


class _Plan(NamedTuple):
    """How the agents run: the blocks of each family, one compiled program and one chunk."""

    irl_agents: list[str]  # ``irl``, and ``irl_target_only`` when the reward can ablate to it
    family_blocks: dict[str, list[Block]]  # ``{"expert" | "irl" | "bc": its blocks}``
    chunk: int  # the chunk and queue size of every call
    shared: SharedProgram


class _Evaluated(NamedTuple):
    """What the fit, BC's grid and the evaluations recorded."""

    fit: dict  # the fit's record (``fit.json``)
    bc_grid: dict  # BC's grid search (``bc_grid.json``)
    done: dict[str, dict]  # ``{family: {block.stage: summary}}``


class _Tables(NamedTuple):
    """The summaries by agent: under each agent's own decoding, as the paper's table reports
    them (IRL and the expert sample, BC takes the argmax), and under both."""

    paper: dict[str, dict]  # ``{agent: summary}`` on the 30 evaluation episodes
    lhs: dict[str, dict]  # ``{agent: summary}`` on the further LHS episodes
    by_decoding: dict[str, dict]  # ``{decoding: {"paper" | "lhs": {agent: summary}}}``


def _start_run(out_dir, quick, seed, progress, mask, modules, dynamics="servo") -> _Run:
    """The configuration, the modules and the stage folder of a run (its arguments stamped, so
    that a rerun with others starts afresh)."""
    config = ReproduceConfig.quick() if quick else ReproduceConfig()
    chosen = default_modules() if modules is None else modules_by_name(modules)
    os.makedirs(out_dir, exist_ok=True)
    fileio.check_writable(os.path.join(out_dir, "results.json"))
    args = {"quick": quick, "seed": seed, "mask": mask, "config": dataclasses.asdict(config)}
    if modules is not None:
        args["modules"] = [m.name for m in chosen]
    if dynamics != "servo":  # a servo run's stamp is what it was before the machines were two
        args["dynamics"] = dynamics
    stages = Stages(out_dir, args)
    env = default_env() if dynamics == "servo" else make_env(EnvConfig(dynamics=dynamics))
    start = time.perf_counter()
    bar = tqdm(total=6, desc="reproduce", disable=not progress, unit="stage")
    return _Run(out_dir, config, chosen, quick, seed, mask, progress, stages, env, start, bar)


def _prior_starts(run: _Run) -> concurrent.futures.Future | None:
    """The fit's starting points (prior draws), unless the fit is done. They depend on the seed
    alone: they are drawn, and their program compiled, on a thread of their own while the
    scenarios are drawn and the demonstrations' program is traced, which keeps one core busy."""
    if run.stages.done("fit.json"):
        return None
    head_start = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="starts")
    starts = head_start.submit(
        inference.prior_starts, run.seed, len(run.modules), run.config.chains
    )
    head_start.shutdown(wait=False)
    return starts


def _scenarios_stage(run: _Run) -> _EpisodeSets:
    """Stage 1: the paper split (seed ``seed``) and the further LHS episodes (``seed + 1``)."""
    stages = run.stages
    with timed(stages, "scenarios", run.bar):
        if not stages.done("lhs.npz"):
            train, test = paper_split(run.seed)
            save_scenarios(stages.path("train.npz"), train)
            save_scenarios(stages.path("eval.npz"), test)
            lhs = sample_scenarios(run.config.lhs_episodes, run.seed + 1)
            save_scenarios(stages.path("lhs.npz"), lhs)
        return _EpisodeSets(
            train=load_scenarios(stages.path("train.npz")),
            test=load_scenarios(stages.path("eval.npz")),
            lhs=load_scenarios(stages.path("lhs.npz")),
        )


def _plan(run: _Run, sets: _EpisodeSets) -> _Plan:
    """Every agent's blocks, and the one compiled pool program that runs them all."""
    config = run.config
    # The target-only ablation exists when the reward has the targeted-placement module.
    targeted = "targeted_placement" in [m.name for m in run.modules]
    irl_agents = ["irl"] + ["irl_target_only"] * targeted
    # Every agent's runs (its demonstrations, then both decodings on both episode sets) go
    # through one compiled pool program, in chunks of one size: the largest family's.
    test, lhs = sets.test, sets.lhs
    runs = {
        "expert_demos": len(sets.train),
        "expert": len(DECODINGS) * (len(test) + min(config.expert_lhs_episodes, len(lhs))),
        "irl": len(irl_agents) * len(DECODINGS) * (len(test) + len(lhs)),
        "bc": len(DECODINGS) * (len(test) + len(lhs)),
    }
    chunk = family_chunk(max(runs.values()), config.chunk_size)
    shared = _shared_program(run.env, run.modules, config)
    parts = {"paper": test, "lhs": lhs}
    blocks = lambda names, limit=None: [
        Block(name, d, part, parts[part] if part == "paper" else parts[part][:limit])
        for part in parts
        for name in names
        for d in DECODINGS
    ]
    family_blocks = {
        "expert": blocks(["expert"], config.expert_lhs_episodes),
        "irl": blocks(irl_agents),
        "bc": blocks(["bc"]),
    }
    return _Plan(irl_agents, family_blocks, chunk, shared)


def _demos_stage(run: _Run, train: Scenarios, plan: _Plan) -> demos_lib.Demos:
    """Stage 2: the expert's demonstrations on the training scenarios, from several styles."""
    config, stages = run.config, run.stages
    with timed(stages, "expert_demos", run.bar):
        if not stages.done("demos.npz"):
            # A member of the shared program: the decisions do not depend on the pool.
            recorded = demos_lib.collect_styled_demos(
                expert.EXPERT,
                run.env,
                train,
                run.seed,
                styles=config.styles,
                chunk_size=config.chunk_size,
                slots=config.slots,
                queue=plan.chunk,
                join=plan.shared.member,
            )
            demos_lib.save_demos(stages.path("demos.npz"), recorded)
        return demos_lib.load_demos(stages.path("demos.npz"))


def _fit_stage(run: _Run, recorded, starts) -> dict:
    """Stage 3: the modular-IRL posterior by NUTS (η sampled) and its trace plot; its record."""
    config = run.config
    with timed(run.stages, "fit", run.bar, relieve=False):
        fit_path = run.stages.path("fit.json")
        if not os.path.exists(fit_path):
            result, record = fitting.fit_demos(
                recorded,
                run.modules,
                env=run.env,
                chains=config.chains,
                warmup=config.warmup,
                samples=config.samples,
                seed=run.seed,
                progress=run.progress,
                sample_eta=True,
                init=None if starts is None else starts.result(),
            )
            inference.plot_traces(result, os.path.join(run.out_dir, "fig_traces.png"))
            inference.write_fit(fit_path, result, record)
        with open(fit_path) as f:
            return json.load(f)


def _bc_stage(run: _Run, recorded) -> dict:
    """Stage 4: BC's grid search on the demonstrations into ``stages/bc`` (once); its record."""
    with timed(run.stages, "bc", run.bar, relieve=False):
        grid_path = run.stages.path("bc_grid.json")
        if not os.path.exists(grid_path):
            grid = bc.train_bc_from_demos(
                recorded,
                run.stages.path("bc"),
                grid=run.config.bc_grid,
                seed=run.seed,
                progress=False,
            )
            fileio.write_json(grid_path, grid)
        with open(grid_path) as f:
            return json.load(f)


def _evaluate(run: _Run, plan: _Plan, family: str, make_policy) -> dict:
    """One family's blocks (``blocks.evaluate_family``); its seconds add to stage ``evaluate``."""
    t = time.perf_counter()
    try:
        return evaluate_family(
            run.stages,
            family,
            plan.family_blocks[family],
            make_policy,
            seed=run.seed,
            env=run.env,
            slots=run.config.slots,
            mask=run.mask,
            chunk=plan.chunk,
        )
    finally:
        run.stages.add_time("evaluate", time.perf_counter() - t)


def _expert_evaluation(run: _Run, plan: _Plan) -> dict:
    """The expert (the default style) under both decodings."""

    def expert_family(todo, greedy):
        styles = [expert.ExpertStyle()] * greedy.size
        return plan.shared.member(expert.expert_policy(run.env, styles, episode_greedy=greedy))

    return _evaluate(run, plan, "expert", expert_family)


def _irl_evaluation(run: _Run, plan: _Plan, record: dict) -> dict:
    """The IRL agent (and its ablation) with the fit's θ; θ and the decoding are data."""
    fit = artefacts.fit_from_record(record, path=run.stages.path("fit.json"))
    thetas = {"irl": fit.theta}
    if "irl_target_only" in plan.irl_agents:
        thetas["irl_target_only"] = modular.single_module_theta(
            fit.theta, fit.modules, "targeted_placement"
        )

    def irl_family(todo, greedy):
        per_run = {
            k: np.concatenate(
                [np.repeat(np.asarray(thetas[b.agent][k], np.float64)[None], b.n, 0) for b in todo]
            )
            for k in ("r", "gamma", "eta")
        }
        return plan.shared.member(
            artefacts.irl_agent(fit, run.env, theta=per_run, episode_greedy=greedy)
        )

    return _evaluate(run, plan, "irl", irl_family)


def _bc_evaluation(run: _Run, plan: _Plan, bc_done: concurrent.futures.Future) -> dict:
    """BC's chosen network, once its grid (``bc_done``) is trained."""
    bc_done.result()  # BC's grid, trained before on the same thread (or its error)
    bc_dir = run.stages.path("bc")
    return _evaluate(
        run,
        plan,
        "bc",
        lambda todo, g: plan.shared.member(artefacts.bc_agent(bc_dir, run.env, episode_greedy=g)),
    )


def _fit_and_evaluate(run: _Run, plan: _Plan, recorded, starts) -> _Evaluated:
    """Stages 3 to 5: the fit, BC's grid and every family's evaluation, on two threads.

    This thread fits, then evaluates the IRL agents; a second trains BC's grid, then evaluates
    the expert (it learns nothing, so it waits for neither) and BC. When the fit and the IRL
    agents are done first, this thread takes over the expert's evaluation if it has not
    started. None of these keeps both cores busy the whole time (NUTS's chains and BC's
    training run on one), so each fills the other's idle core; every evaluation is a call of
    the shared program, whose decisions depend only on each episode's key, so the results are
    those of one thread.
    """
    with concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="second") as second:
        try:
            bc_done = second.submit(_bc_stage, run, recorded)
            expert_done = second.submit(_expert_evaluation, run, plan)
            bc_evaluated = second.submit(_bc_evaluation, run, plan, bc_done)
            fit = _fit_stage(run, recorded, starts)
            done = {"irl": _irl_evaluation(run, plan, fit)}
            if expert_done.cancel():  # not started: the second thread is still on BC
                done["expert"] = _expert_evaluation(run, plan)
            else:
                done["expert"] = expert_done.result()
            bc_grid, done["bc"] = bc_done.result(), bc_evaluated.result()
        except BaseException:
            # What has not started does not start; BC's grid, if it is training, finishes (a
            # rerun reuses it), as does an evaluation under way.
            second.shutdown(cancel_futures=True)
            raise
    run.bar.update(1)  # the evaluate stage
    relieve_memory_maps()
    return _Evaluated(fit, bc_grid, done)


def _tables(plan: _Plan, done: dict) -> _Tables:
    """Every block's summary (``done``: ``{family: {block.stage: summary}}``) by agent."""
    by_decoding = {d: {"paper": {}, "lhs": {}} for d in DECODINGS}
    for family in ("irl", "bc", "expert"):
        family_done = done[family]
        for blk in plan.family_blocks[family]:
            by_decoding[blk.decoding][blk.part][blk.agent] = family_done[blk.stage]
    own = {"irl": "sample", "irl_target_only": "sample", "bc": "greedy", "expert": "sample"}
    own = {name: d for name, d in own.items() if name in by_decoding[d]["paper"]}
    paper = {name: by_decoding[d]["paper"][name] for name, d in own.items()}
    lhs_eval = {name: by_decoding[d]["lhs"][name] for name, d in own.items()}
    return _Tables(paper, lhs_eval, by_decoding)


def _timing(run: _Run) -> dict:
    """Every stage's seconds over every run, ``total`` with this one's added, and
    ``this_run``."""
    this_run = time.perf_counter() - run.start
    run.stages.add_time("total", this_run)
    return dict(run.stages.timing, this_run=round(this_run, 3))


def _results(
    run: _Run, sets: _EpisodeSets, tables: _Tables, evaluated: _Evaluated, timing: dict
) -> dict[str, Any]:
    """The ``results.json`` record; the per-episode outcomes stay in the stages' files."""
    strip = lambda d: {k: v for k, v in d.items() if k not in ("success", "collided")}
    return {
        "protocol": {
            "train_episodes": len(sets.train),
            "eval_episodes": len(sets.test),
            "lhs_episodes": len(sets.lhs),
            "expert_lhs_episodes": min(run.config.expert_lhs_episodes, len(sets.lhs)),
            "styles": run.config.styles,
            "seed": run.seed,
            "scenario_seeds": {"paper_split": run.seed, "lhs": run.seed + 1},
            "quick": run.quick,
            "dynamics": run.env.config.dynamics,
        },
        "paper": {k: strip(v) for k, v in tables.paper.items()},
        "lhs": {k: strip(v) for k, v in tables.lhs.items()},
        "decoding": {
            d: {part: {k: strip(v) for k, v in runs.items()} for part, runs in parts.items()}
            for d, parts in tables.by_decoding.items()
        },
        "fit": evaluated.fit,
        "bc_grid": evaluated.bc_grid,
        "timing_s": timing,
        "versions": versions(),
    }


def reproduce(
    out_dir: str = "results",
    *,
    quick: bool = False,
    seed: int = 0,
    progress: bool = True,
    mask: str | None = None,
    modules=None,
    dynamics: str = "servo",
) -> dict[str, Any]:
    """Run the protocol; write ``results.json``, ``report.md`` and figures into ``out_dir``.

    Every agent (IRL, its target-only ablation, BC, the expert) is evaluated under both
    decodings on the same episodes; ``paper`` and ``lhs`` hold each agent's own decoding (IRL
    and the expert sample, BC takes the argmax), ``decoding`` both. The demonstrations are
    recorded under the ``oracle`` mask (a demonstrator is competent); ``mask`` is the
    evaluations' (``EnvConfig.mask`` by default).

    Args:
      modules: the IRL reward's modules, names of ``modules.available_modules()`` (a sequence or
        one comma-separated string); the paper's two when None.
      dynamics: the machine every stage runs on (``EnvConfig.dynamics``); the IRL agent's
        lookahead stays kinematic (``fit --lookahead dynamic`` fits one through the dynamics).

    Returns:
      The ``results.json`` record; its ``compile`` (``CompileBudget``) is what this run
      compiled, as ``timing_s.this_run`` is its time (a resumed run compiles less).
    """
    with CompileBudget() as budget:
        run = _start_run(out_dir, quick, seed, progress, mask, modules, dynamics)
        starts = _prior_starts(run)
        sets = _scenarios_stage(run)
        plan = _plan(run, sets)
        recorded = _demos_stage(run, sets.train, plan)
        evaluated = _fit_and_evaluate(run, plan, recorded, starts)
        tables = _tables(plan, evaluated.done)
        with timed(run.stages, "figures", run.bar):
            write_figures(
                out_dir, run.stages, run.env, sets.test, sets.lhs, tables.paper, tables.lhs
            )
        run.bar.close()
    results = dict(_results(run, sets, tables, evaluated, _timing(run)), compile=budget.as_dict())
    fileio.write_json(os.path.join(out_dir, "results.json"), results)
    with fileio.atomic_open(os.path.join(out_dir, "report.md"), "w") as f:
        f.write(report_markdown(results))
    return results
