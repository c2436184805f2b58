"""The ``excavator-jax`` command line: parse, validate, call the library, write files.

Every subcommand is a thin wrapper over a function one import away. Bad input (a missing or
corrupt file, a value out of range, an unwritable output folder) ends the command with one line
on standard error and exit status 2, before any output file is written.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import textwrap

from excavator_jax.errors import InputError


class UsageError(Exception):
    """A problem with what the user asked for: reported in one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        raise UsageError(f"{self.prog}: {message}")


def _int_at_least(minimum: int, what: str):
    """An argparse type for an integer ``>= minimum``, naming ``what`` in its errors."""
    kind = "positive" if minimum == 1 else "non-negative"

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer {what}, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected a {kind} {what}, got {value}")
        return value

    return parse


_positive_int = _int_at_least(1, "count")
_seed = _int_at_least(0, "seed")
_index = _int_at_least(0, "scenario index")


def _cmd_scenarios(args) -> None:
    from excavator_jax import fileio, scenarios

    fileio.check_writable(args.out)
    batch = scenarios.sample_scenarios(args.n, args.seed)
    scenarios.save_scenarios(args.out, batch)
    print(f"wrote {len(batch)} scenarios (seed {args.seed}) to {args.out}")


def _cmd_demos(args) -> None:
    from excavator_jax import demos, fileio, policies, scenarios
    from excavator_jax.env import default_env

    fileio.check_writable(args.out)
    batch = scenarios.load_scenarios(args.scenarios)
    env = default_env()
    if args.styles is not None:
        recorded = policies.collect_styled_demos(
            args.policy, env, batch, args.seed, args.styles, decoding=args.decoding, mask=args.mask
        )
    else:
        policy = policies.policy_from_spec(args.policy, env, decoding=args.decoding)
        recorded = demos.collect_demos(
            policy, batch, args.seed, env=env, meta={"policy": args.policy}, mask=args.mask
        )
    demos.save_demos(args.out, recorded)
    rate = float(recorded.success.mean())
    print(f"wrote {len(recorded)} episodes by {args.policy} (success {rate:.0%}) to {args.out}")


def _cmd_fit(args) -> None:
    from excavator_jax import demos, features, fileio, inference, pipeline
    from excavator_jax import modules as module_lib

    fileio.check_writable(args.out)
    fileio.check_writable(inference.draws_path(args.out))
    modules = None if args.modules is None else module_lib.modules_by_name(args.modules)
    default = features.lookahead_to_dict(features.LookaheadConfig())
    lookahead = features.lookahead_from_dict(dict(default, spatial_step=args.spatial_step))
    recorded = demos.load_demos(args.demos)
    result, record = pipeline.fit_demos(
        recorded,
        modules,
        lookahead=lookahead,
        chains=args.chains,
        warmup=args.warmup,
        samples=args.samples,
        seed=args.seed,
        sample_eta=args.sample_eta,
    )
    draws = inference.write_fit(args.out, result, record)
    traces = _beside(args.out, "_traces.png")
    inference.plot_traces(result, traces)
    d = record["diagnostics"]
    print(
        f"wrote {args.out} (R-hat max {d['rhat_max']:.3f}, ESS min {d['ess_bulk_min']:.0f}, "
        f"{d['divergences']} divergences), {draws} and {traces}"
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


def _irl_draws(spec: str, count: int):
    """θ of ``count`` posterior draws of the fit an ``irl:FIT.json`` spec names, and its modules."""
    from excavator_jax import fileio, inference

    kind, _, path = spec.partition(":")
    if kind != "irl" or not path:
        raise UsageError(f"--draws: only an irl:FIT.json policy has posterior draws, got {spec}")
    record = fileio.read_json(path, f"policy {spec!r}")
    try:
        _, modules = inference.params_from_json(record)
    except InputError as err:
        raise InputError(f"policy {spec!r}: invalid fit file: {err}") from None
    draws = inference.load_draws(path, record, len(modules))
    return inference.thin_draws(draws, count), modules


def _cmd_evaluate(args) -> None:
    from excavator_jax import evaluation, fileio, policies, scenarios
    from excavator_jax.env import default_env

    fileio.check_writable(args.out)
    decoding = _decoding(args)
    batch = scenarios.load_scenarios(args.scenarios)
    env = default_env()
    # Finished chunks wait here, so that a killed run resumes; removed once the outputs exist.
    partial = args.out + ".partial"
    stamp = {"spec": args.policy, "files": _spec_digest(args.policy)}
    options = dict(
        chunk_size=args.chunk_size,
        slots=args.slots,
        checkpoint=partial,
        stamp=stamp,
        mask=args.mask,
    )
    draw = None
    if args.draws is not None:
        thetas, modules = _irl_draws(args.policy, args.draws)
        summary, results, draw = evaluation.evaluate_draws(
            env, thetas, batch, args.seed, modules, decoding or "sample", **options
        )
    else:
        policy = policies.policy_from_spec(args.policy, env, decoding=decoding)
        summary, results = evaluation.evaluate(policy, batch, args.seed, env=env, **options)
    summary["policy"] = args.policy
    csv_path = evaluation.write_evaluation(args.out, summary, results, draw)
    shutil.rmtree(partial, ignore_errors=True)
    lo, hi = summary["success_ci95"]
    runs = f" ({args.draws} draws each)" if args.draws is not None else ""
    print(
        f"{args.policy} ({summary['decoding']}, mask {summary['mask']}): success {summary['success_rate']:.1%} (95% CI "
        f"{lo:.1%}-{hi:.1%}) on {len(batch)} episodes{runs}; wrote {args.out} and {csv_path}"
    )


def _cmd_train_bc(args) -> None:
    from excavator_jax import bc, demos, fileio

    fileio.check_writable_folder(args.out)
    recorded = demos.load_demos(args.demos)
    os.makedirs(args.out, exist_ok=True)
    grid = bc.train_bc_from_demos(recorded, args.out, grid=args.grid, seed=args.seed)
    fileio.write_json(os.path.join(args.out, "grid.json"), grid)
    best = grid["best"]
    print(
        f"BC width {best['width']} depth {best['depth']} dropout {best['dropout']} lr "
        f"{best['learning_rate']:g}: val. accuracy {best['val_accuracy']:.3f}; saved to {args.out}"
    )


def _cmd_reproduce(args) -> None:
    from excavator_jax import fileio, reproduce

    fileio.check_writable_folder(args.out)
    results = reproduce.reproduce(args.out, quick=args.quick, seed=args.seed, modules=args.modules)
    paper = results["paper"]
    print(
        f"IRL {paper['irl']['success_rate']:.0%}, BC {paper['bc']['success_rate']:.0%}, expert "
        f"{paper['expert']['success_rate']:.0%} on {paper['irl']['n_episodes']} evaluation "
        f"episodes; wrote {args.out}/results.json and {args.out}/report.md "
        f"({results['timing_s']['this_run']:.0f} s)"
    )


def _load_bench():
    """``experiments/bench.py`` of the repository this package was installed from (editable)."""
    import importlib

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    if not os.path.isfile(os.path.join(root, "experiments", "bench.py")):
        raise InputError(
            f"bench: no experiments/bench.py beside the package in {root!r} "
            "(the benchmarks need a source checkout: pip install -e .)"
        )
    if root not in sys.path:
        sys.path.insert(0, root)
    return importlib.import_module("experiments.bench")


def _cmd_bench(args) -> None:
    from excavator_jax import fileio

    fileio.check_writable(args.out)
    bench = _load_bench()
    config = bench.config_for(args.quick, args.seed, args.episodes)
    record = bench.run_bench(args.out, config, quick=args.quick)
    e, n, v = record["eval_irl"], record["nuts"], record["env"]
    print(
        f"eval_irl {e['ratio']:.2f}x (JAX {e['jax_s']:.2f} s, native {e['native_s']:.2f} s), "
        f"nuts {n['ratio']:.2f}x, env {v['ratio']:.2f}x; wrote {args.out} and "
        f"{bench.scaling_png(args.out)}"
    )


def _cmd_teleop(args) -> None:
    from excavator_jax import demos, fileio, scenarios, teleop
    from excavator_jax.env import default_env

    fileio.check_writable(args.out)
    exists = os.path.exists(args.out)
    if exists and not args.append:
        raise InputError(f"--out: {args.out} exists (pass --append to add the episode to it)")
    batch = scenarios.load_scenarios(args.scenarios)
    if args.index >= len(batch):
        raise InputError(f"--index: {args.index} is out of range for {len(batch)} scenarios")
    old = demos.load_demos(args.out) if exists else None
    if not teleop.has_display():
        raise InputError(
            "teleop: no display found (set DISPLAY, or run on a machine with a screen)"
        )
    env = default_env()
    if old is not None and old.actions.shape[1] != env.config.max_decisions:
        raise InputError(
            f"--append: {args.out} has {old.actions.shape[1]} decisions per episode, "
            f"expected {env.config.max_decisions}"
        )
    meta = {"scenarios": os.path.basename(args.scenarios), "index": args.index}
    recorded = teleop.run_viewer(
        env, batch[args.index], args.seed, meta=meta, operator=args.operator
    )
    if recorded is None:
        raise InputError(f"teleop: aborted before the episode ended; nothing written to {args.out}")
    total = teleop.save_episode(args.out, recorded, append=args.append)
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


def _add_mask(parser, default: str) -> None:
    from excavator_jax.config import MASKS

    parser.add_argument(
        "--mask",
        choices=MASKS,
        default=None,
        help="action-mask variant: oracle (joint limits and every collider), no_rover, "
        "no_obstacles (rock and rover left to the agent), limits (joint ranges only); "
        f"default {default}",
    )


def _add_modules(parser) -> None:
    from excavator_jax.modules import available_modules

    parser.add_argument(
        "--modules",
        default=None,
        metavar="NAME,NAME,...",
        help=f"the reward's modules by name, of {', '.join(available_modules())}; default: the "
        "paper's two (obstacle_avoidance,targeted_placement)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="excavator-jax", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("scenarios", help="draw LHS scenarios and save them as .npz")
    p.add_argument("--n", type=_positive_int, required=True, help="number of scenarios")
    p.add_argument("--seed", type=_seed, default=0, help="LHS seed (default 0)")
    p.add_argument("--out", required=True, help="output .npz file")
    p.set_defaults(func=_cmd_scenarios)

    from excavator_jax.policies import SPEC_HELP
    from excavator_jax.policy import DECODINGS

    p = sub.add_parser("demos", help="record a policy's episodes as a demonstration set")
    p.add_argument("--scenarios", required=True, help="scenario .npz (excavator-jax scenarios)")
    p.add_argument("--policy", required=True, help=f"policy spec: {SPEC_HELP}")
    p.add_argument("--seed", type=_seed, default=0, help="seed of the episodes (default 0)")
    p.add_argument(
        "--styles",
        type=_positive_int,
        default=None,
        help="with --policy expert or human: K distinct demonstrator styles across the scenarios",
    )
    p.add_argument(
        "--decoding",
        choices=DECODINGS,
        default=None,
        help="greedy (best action) or sample; default: the policy's own (see evaluate --help)",
    )
    _add_mask(p, "oracle (a demonstrator is competent)")
    p.add_argument("--out", required=True, help="output demonstration .npz")
    p.set_defaults(func=_cmd_demos)

    p = sub.add_parser("fit", help="fit the modular-IRL posterior to demonstrations with NUTS")
    p.add_argument("--demos", required=True, help="demonstration .npz (excavator-jax demos)")
    p.add_argument("--out", required=True, help="output fit .json (trace plot beside it)")
    p.add_argument("--chains", type=_positive_int, default=4)
    p.add_argument("--warmup", type=_positive_int, default=500)
    p.add_argument("--samples", type=_positive_int, default=1000)
    p.add_argument("--seed", type=_seed, default=0)
    p.add_argument(
        "--sample-eta",
        action="store_true",
        help="sample the softmax temperature eta too (default: fixed at 0.1)",
    )
    _add_modules(p)
    p.add_argument(
        "--spatial-step",
        type=_int_at_least(0, "lookahead step"),
        default=None,
        help="lookahead step of the spatial distances (default: the end of the lookahead, 8); "
        "recorded in the fit, and its agent acts with it",
    )
    p.set_defaults(func=_cmd_fit)

    p = sub.add_parser("evaluate", help="evaluate a policy on scenarios (vmapped, chunked)")
    p.add_argument("--policy", required=True, help=f"policy spec: {SPEC_HELP}")
    p.add_argument("--scenarios", required=True, help="scenario .npz")
    p.add_argument("--out", required=True, help="output .json (per-episode CSV beside it)")
    p.add_argument("--seed", type=_seed, default=0)
    p.add_argument(
        "--chunk-size",
        type=_positive_int,
        default=1024,
        help="episodes per jitted call; a killed run resumes from the finished chunks",
    )
    p.add_argument("--slots", type=_positive_int, default=256, help="episodes stepped in parallel")
    p.add_argument(
        "--decoding",
        choices=DECODINGS,
        default=None,
        help="greedy (the best allowed action) or sample (a draw from the softmax), for every "
        "agent; default: the agent's own (irl, expert: sample; bc: greedy), written to E.json",
    )
    p.add_argument("--greedy", action="store_true", help="alias of --decoding greedy")
    _add_mask(p, "oracle")
    p.add_argument(
        "--draws",
        type=_positive_int,
        default=None,
        help="with --policy irl:FIT.json: evaluate S posterior draws (evenly thinned over chains "
        "and iterations) each on every scenario, in one compiled program",
    )
    p.set_defaults(func=_cmd_evaluate)

    p = sub.add_parser("train-bc", help="train the behaviour-cloning baseline (grid search)")
    p.add_argument("--demos", required=True, help="demonstration .npz")
    p.add_argument("--out", required=True, help="checkpoint folder (policy spec bc:DIR)")
    p.add_argument(
        "--grid",
        choices=("paper", "quick", "none"),
        default="paper",
        help="paper: the 81-configuration grid; quick: 4 configurations; none: the paper's choice",
    )
    p.add_argument("--seed", type=_seed, default=0)
    p.set_defaults(func=_cmd_train_bc)

    p = sub.add_parser("reproduce", help="the paper's protocol end to end, with a report")
    p.add_argument("--out", default="results", help="output folder (default results/)")
    p.add_argument("--quick", action="store_true", help="smaller counts, same stages and outputs")
    p.add_argument("--seed", type=_seed, default=0)
    _add_modules(p)
    p.set_defaults(func=_cmd_reproduce)

    p = sub.add_parser("bench", help="time the library against native MuJoCo and NumPyro peers")
    p.add_argument("--out", default="bench.json", help="output .json (scaling plot beside it)")
    p.add_argument("--quick", action="store_true", help="tiny sizes, same stages and outputs")
    p.add_argument("--seed", type=_seed, default=0)
    p.add_argument(
        "--episodes", type=_positive_int, default=None, help="episodes of eval_irl (default 1000)"
    )
    p.set_defaults(func=_cmd_bench)

    from excavator_jax import teleop

    p = sub.add_parser(
        "teleop",
        help="drive one scenario from the keyboard in the MuJoCo viewer and record it as demos",
        description=textwrap.fill(
            f"Opens the MuJoCo viewer on one scenario: {teleop.OVERHEAD_SECONDS:g} s of overhead "
            "view, then one decision per decision_dt of wall time with the held key until the "
            "episode ends, recorded as a demonstration episode. A key stays held until another "
            "action key or Space replaces it. Needs a display."
        )
        + "\n\nkeys:\n"
        + teleop.keys_help(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--scenarios", required=True, help="scenario .npz (excavator-jax scenarios)")
    p.add_argument(
        "--index", type=_index, required=True, help="which scenario of the file (from 0)"
    )
    p.add_argument("--out", required=True, help="output demonstration .npz")
    p.add_argument("--append", action="store_true", help="add the episode to an existing --out")
    p.add_argument("--seed", type=_seed, default=0, help="seed stored with the episode (default 0)")
    p.add_argument("--operator", default=None, help="operator name stored in the metadata")
    p.set_defaults(func=_cmd_teleop)
    return parser


def _use_host_cores() -> None:
    """Give JAX one CPU device per core (before its backend starts), so that evaluations and
    demos run one episode pool per core (``rollout.ChunkRunner``); results are the same on any
    number of devices. ``EXCAVATOR_JAX_CPU_DEVICES=N`` sets the count (1: a single device); a
    device count already in ``XLA_FLAGS`` is left alone."""
    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return
    text = os.environ.get("EXCAVATOR_JAX_CPU_DEVICES", str(os.cpu_count() or 1))
    try:
        count = int(text)
    except ValueError:
        raise UsageError(f"EXCAVATOR_JAX_CPU_DEVICES: expected an integer, got {text!r}") from None
    if count < 1:
        raise UsageError(f"EXCAVATOR_JAX_CPU_DEVICES: expected a positive count, got {count}")
    import jax

    try:
        jax.config.update("jax_num_cpu_devices", count)
    except RuntimeError:
        pass  # the backend is already running (main called in-process): keep its devices


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``excavator-jax`` console script; returns the exit status."""
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    try:
        args = build_parser().parse_args(argv)
        _use_host_cores()
        from excavator_jax.cache import enable_compilation_cache

        enable_compilation_cache()
        args.func(args)
    except (UsageError, InputError) as err:
        print(f"error: {err}".replace("\n", " "), file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
