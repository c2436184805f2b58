"""The command line's subcommands: each validates, calls the library and writes files.

``excavator_jax.apps.cli`` parses the arguments and calls one of these with them; everything a command
does is a library call one import away. Bad input raises ``InputError`` (or ``UsageError``, a
contradiction between flags), which the command line reports in one line with exit status 2. A
command checks its output path before it imports the library (JAX, MJX: seconds), so that an
unwritable folder is reported at once.
"""

from __future__ import annotations

import os
import shutil

from excavator_jax.core import fileio
from excavator_jax.core.errors import InputError, UsageError


def _env(dynamics: str | None):
    """The environment of the ``--dynamics`` machine (the shared default one for servo)."""
    from excavator_jax.sim.config import EnvConfig
    from excavator_jax.sim.env import default_env, make_env

    if dynamics in (None, "servo"):
        return default_env()
    return make_env(EnvConfig(dynamics=dynamics))


def cmd_scenarios(args) -> None:
    fileio.check_writable(args.out)
    from excavator_jax.sim import scenarios

    batch = scenarios.sample_scenarios(args.n, args.seed)
    scenarios.save_scenarios(args.out, batch)
    print(f"wrote {len(batch)} scenarios (seed {args.seed}) to {args.out}")


def cmd_demos(args) -> None:
    fileio.check_writable(args.out)
    from excavator_jax.runs import demos, registry
    from excavator_jax.sim import scenarios

    batch = scenarios.load_scenarios(args.scenarios)
    env = _env(args.dynamics)
    if args.styles is not None:
        recorded = registry.styled_demos_from_spec(
            args.policy, env, batch, args.seed, args.styles, decoding=args.decoding, mask=args.mask
        )
    else:
        policy = registry.policy_from_spec(args.policy, env, decoding=args.decoding)
        recorded = demos.collect_demos(
            policy, batch, args.seed, env=env, meta={"policy": args.policy}, mask=args.mask
        )
    demos.save_demos(args.out, recorded)
    rate = float(recorded.success.mean())
    print(f"wrote {len(recorded)} episodes by {args.policy} (success {rate:.0%}) to {args.out}")


def cmd_fit(args) -> None:
    fileio.check_writable(args.out)
    from excavator_jax.irl import features, inference
    from excavator_jax.irl import modules as module_lib
    from excavator_jax.runs import demos, fitting

    fileio.check_writable(inference.draws_path(args.out))
    fileio.check_writable(inference.netcdf_path(args.out))
    modules = None if args.modules is None else module_lib.modules_by_name(args.modules)
    default = features.lookahead_to_dict(features.LookaheadConfig())
    lookahead = features.lookahead_from_dict(
        dict(default, spatial_step=args.spatial_step, rollout=args.lookahead)
    )
    recorded = demos.load_demos(args.demos)
    dynamics = args.dynamics or recorded.meta.get("dynamics", "servo")
    fixed = args.fix_eta is not None
    result, record = fitting.fit_demos(
        recorded,
        modules,
        env=_env(dynamics),
        lookahead=lookahead,
        chains=args.chains,
        warmup=args.warmup,
        samples=args.samples,
        seed=args.seed,
        sample_eta=not fixed,
        prior=inference.Prior(eta=args.fix_eta) if fixed else inference.Prior(),
    )
    draws = inference.write_fit(args.out, result, record)
    netcdf = inference.netcdf_path(args.out)
    traces = _beside(args.out, "_traces.png")
    inference.plot_traces(result, traces)
    d = record["diagnostics"]
    print(
        f"wrote {args.out} (R-hat max {d['rhat_max']:.3f}, ESS min {d['ess_bulk_min']:.0f}, "
        f"{d['divergences']} divergences, {record['timing_s']['total']:.1f} s), {draws}, "
        f"{netcdf} and {traces}"
    )


def cmd_calibrate(args) -> None:
    from excavator_jax.core import processes

    procs = processes.current()
    if procs.main:
        fileio.check_writable(args.out)
    from excavator_jax.studies import calibrate

    if procs.main:
        fileio.check_writable(calibrate.ranks_png(args.out))
    config = calibrate.CalibrateConfig(n=args.n, episodes=args.episodes, seed=args.seed)
    record = calibrate.calibrate(args.out, config)
    if not procs.main:
        print(f"process {procs.index} of {procs.count}: done; process 0 writes {args.out}")
        return
    p, cover = record["uniformity_p"], record["coverage90"].values()
    print(
        f"calibrate: uniformity p >= {min(p.values()):.3f}, 90 % coverage {min(cover):.2f}-"
        f"{max(cover):.2f}; wrote {args.out} and {calibrate.ranks_png(args.out)}"
    )


def _spec_digest(spec: str) -> str:
    """SHA-256 of the files a policy spec names (``irl:FILE``, ``bc:DIR``); empty for none."""
    import hashlib

    _, _, path = spec.partition(":")
    digest = hashlib.sha256()
    if os.path.isdir(path):
        files = sorted(os.path.join(path, name) for name in os.listdir(path))
    else:
        files = [path] if os.path.isfile(path) else []
    for name in files:
        if os.path.isfile(name):
            digest.update(os.path.basename(name).encode())
            with open(name, "rb") as f:
                digest.update(f.read())
    return digest.hexdigest() if files else ""


def _decoding(args) -> str | None:
    """``--decoding``, with ``--greedy`` as its alias; None: the agent's own default."""
    if args.greedy and args.decoding not in (None, "greedy"):
        raise UsageError(f"--greedy contradicts --decoding {args.decoding}")
    return "greedy" if args.greedy else args.decoding


def cmd_evaluate(args) -> None:
    from excavator_jax.core import processes

    procs = processes.current()
    if procs.main:  # process 0 writes the outputs (and keeps the finished chunks)
        fileio.check_writable(args.out)
    from excavator_jax.runs import artefacts, evaluation, registry
    from excavator_jax.sim import scenarios

    decoding = _decoding(args)
    batch = scenarios.load_scenarios(args.scenarios)
    env = _env(args.dynamics)
    # Finished chunks wait here, so that a killed run resumes; removed once the outputs exist.
    partial = args.out + ".partial"
    stamp = {"spec": args.policy, "files": _spec_digest(args.policy)}
    if env.hydraulic:  # a servo run's stamp is what it was before the machines were two
        stamp["dynamics"] = env.config.dynamics
    options = dict(
        env=env,
        chunk_size=args.chunk_size,
        slots=args.slots,
        checkpoint=partial,
        stamp=stamp,
        mask=args.mask,
    )
    draw = None
    if args.draws is not None:
        kind, _, path = args.policy.partition(":")
        if kind != "irl" or not path:
            raise UsageError(
                f"--draws: only an irl:FIT.json policy has posterior draws, got {args.policy}"
            )
        fit = artefacts.load_fit(path, draws=args.draws)
        policy = artefacts.irl_agent(fit, env, decoding=decoding or "sample")
        summary, results, draw = evaluation.evaluate_contexts(policy, batch, args.seed, **options)
    else:
        policy = registry.policy_from_spec(args.policy, env, decoding=decoding)
        summary, results = evaluation.evaluate(policy, batch, args.seed, **options)
    summary["policy"] = args.policy
    summary["dynamics"] = env.config.dynamics
    if not procs.main:
        print(f"process {procs.index} of {procs.count}: done; process 0 writes {args.out}")
        return
    summary.update(processes.processes_record())
    csv_path = evaluation.write_evaluation(args.out, summary, results, draw)
    shutil.rmtree(partial, ignore_errors=True)
    lo, hi = summary["success_ci95"]
    runs = f" ({args.draws} draws each)" if args.draws is not None else ""
    print(
        f"{args.policy} ({summary['decoding']}, mask {summary['mask']}): success {summary['success_rate']:.1%} (95% CI "
        f"{lo:.1%}-{hi:.1%}) on {len(batch)} episodes{runs}; wrote {args.out} and {csv_path}"
    )


def cmd_train_bc(args) -> None:
    fileio.check_writable_folder(args.out)
    from excavator_jax.agents import bc
    from excavator_jax.runs import demos

    recorded = demos.load_demos(args.demos)
    os.makedirs(args.out, exist_ok=True)
    grid = bc.train_bc_from_demos(recorded, args.out, grid=args.grid, seed=args.seed)
    fileio.write_json(os.path.join(args.out, "grid.json"), grid)
    best = grid["best"]
    print(
        f"BC width {best['width']} depth {best['depth']} dropout {best['dropout']} lr "
        f"{best['learning_rate']:g}: val. accuracy {best['val_accuracy']:.3f}; saved to {args.out}"
    )


def cmd_reproduce(args) -> None:
    fileio.check_writable_folder(args.out)
    from excavator_jax.studies.reproduce import protocol as reproduce

    results = reproduce.reproduce(
        args.out,
        quick=args.quick,
        seed=args.seed,
        mask=args.mask,
        modules=args.modules,
        dynamics=args.dynamics,
    )
    paper = results["paper"]
    print(
        f"IRL {paper['irl']['success_rate']:.0%}, BC {paper['bc']['success_rate']:.0%}, expert "
        f"{paper['expert']['success_rate']:.0%} on {paper['irl']['n_episodes']} evaluation "
        f"episodes; wrote {args.out}/results.json and {args.out}/report.md "
        f"({results['timing_s']['this_run']:.0f} s)"
    )


def cmd_study(args) -> None:
    from excavator_jax.core import processes

    procs = processes.current()
    if procs.main:
        fileio.check_writable_folder(args.out)
    from excavator_jax.studies.study import protocol as study

    masks = None if args.mask is None else tuple(m.strip() for m in args.mask.split(","))
    record = study.run_study(
        args.out,
        quick=args.quick,
        seeds=args.seeds,
        seed=args.seed,
        episodes=args.episodes,
        masks=masks,
        human=not args.no_human,
        dynamics=args.dynamics,
    )
    if not procs.main:
        print(f"process {procs.index} of {procs.count}: done; process 0 writes {args.out}")
        return
    held = sum(v["verdict"] == "holds" for v in record["verdicts"])
    print(
        f"{len(record['verdicts'])} verdicts ({held} hold) over {record['protocol']['seeds']} "
        f"seeds; wrote {args.out}/study.json and {args.out}/study.md "
        f"({record['timing_s']['this_run']:.0f} s)"
    )


def cmd_bench(args) -> None:
    fileio.check_writable(args.out)
    from excavator_jax.studies.bench import config, suite

    sizes = config.config_for(args.quick, args.seed, args.episodes)
    record = suite.run_bench(args.out, sizes, quick=args.quick, only=args.only)
    print(f"{suite.headline(record)}; wrote {args.out}")


def cmd_teleop(args) -> None:
    import math

    if not (math.isfinite(args.overview) and args.overview >= 0):
        raise InputError(
            f"--overview: expected a non-negative number of seconds, got {args.overview}"
        )
    if not (math.isfinite(args.dead_zone) and 0 <= args.dead_zone < 1):
        raise InputError(f"--dead-zone: expected a value in [0, 1), got {args.dead_zone}")
    fileio.check_writable(args.out)
    from excavator_jax.apps.teleop import recorder, session
    from excavator_jax.runs import demos
    from excavator_jax.sim import scenarios

    exists = os.path.exists(args.out)
    if exists and not args.append:
        raise InputError(f"--out: {args.out} exists (pass --append to add the episode to it)")
    batch = scenarios.load_scenarios(args.scenarios)
    if args.index >= len(batch):
        raise InputError(f"--index: {args.index} is out of range for {len(batch)} scenarios")
    old = demos.load_demos(args.out) if exists else None
    if not recorder.has_display():
        raise InputError(
            "teleop: no display found (set DISPLAY, or run on a machine with a screen)"
        )
    env = _env(args.dynamics)
    if old is not None and old.actions.shape[1] != env.config.max_decisions:
        raise InputError(
            f"--append: {args.out} has {old.actions.shape[1]} decisions per episode, "
            f"expected {env.config.max_decisions}"
        )
    meta = {
        "scenarios": os.path.basename(args.scenarios),
        "index": args.index,
        "dynamics": env.config.dynamics,
    }
    recorded = session.run_viewer(
        env,
        batch[args.index],
        args.seed,
        overhead_s=args.overview,
        dead_zone=args.dead_zone,
        meta=meta,
        operator=args.operator,
    )
    if recorded is None:  # not an error: the operator chose to stop (exit status 0)
        print(f"teleop: aborted before the episode ended; nothing written to {args.out}")
        return
    total = recorder.save_episode(args.out, recorded, append=args.append)
    outcome = (
        "success" if recorded.success[0] else "collision" if recorded.collided[0] else "timeout"
    )
    print(
        f"wrote episode {len(total) - 1} ({outcome}, {int(recorded.lengths[0])} decisions) "
        f"to {args.out} ({len(total)} episodes)"
    )


def _beside(path: str, suffix: str) -> str:
    root, _ = os.path.splitext(path)
    return root + suffix
