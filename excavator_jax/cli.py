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
        if args.policy != "expert":
            raise ValueError(
                f"--styles: only the expert policy has styles, got --policy {args.policy}"
            )
        from excavator_jax import expert

        recorded = expert.collect_expert_demos(env, batch, args.seed, styles=args.styles)
    else:
        policy = policies.policy_from_spec(args.policy, env)
        recorded = demos.collect_demos(
            policy, batch, args.seed, env=env, meta={"policy": args.policy}
        )
    demos.save_demos(args.out, recorded)
    rate = float(recorded.success.mean())
    print(f"wrote {len(recorded)} episodes by {args.policy} (success {rate:.0%}) to {args.out}")


def _cmd_fit(args) -> None:
    from excavator_jax import demos, features, fileio, inference

    fileio.check_writable(args.out)
    recorded = demos.load_demos(args.demos)
    result, record = features.fit_demos(
        recorded,
        chains=args.chains,
        warmup=args.warmup,
        samples=args.samples,
        seed=args.seed,
        sample_eta=args.sample_eta,
    )
    fileio.write_json(args.out, record)
    traces = _beside(args.out, "_traces.png")
    inference.plot_traces(result, traces)
    d = record["diagnostics"]
    print(
        f"wrote {args.out} (R-hat max {d['rhat_max']:.3f}, ESS min {d['ess_bulk_min']:.0f}, "
        f"{d['divergences']} divergences) and {traces}"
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


def _cmd_evaluate(args) -> None:
    from excavator_jax import evaluation, fileio, policies, scenarios
    from excavator_jax.env import default_env

    fileio.check_writable(args.out)
    batch = scenarios.load_scenarios(args.scenarios)
    env = default_env()
    policy = policies.policy_from_spec(args.policy, env, greedy=args.greedy)
    # Finished chunks wait here, so that a killed run resumes; removed once the outputs exist.
    partial = args.out + ".partial"
    stamp = {"spec": args.policy, "greedy": args.greedy, "files": _spec_digest(args.policy)}
    summary, results = evaluation.evaluate(
        policy,
        batch,
        args.seed,
        env=env,
        chunk_size=args.chunk_size,
        slots=args.slots,
        checkpoint=partial,
        stamp=stamp,
    )
    summary["policy"] = args.policy
    csv_path = evaluation.write_evaluation(args.out, summary, results)
    shutil.rmtree(partial, ignore_errors=True)
    lo, hi = summary["success_ci95"]
    print(
        f"{args.policy}: success {summary['success_rate']:.1%} (95% CI {lo:.1%}-{hi:.1%}) on "
        f"{summary['n_episodes']} episodes; wrote {args.out} and {csv_path}"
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
    results = reproduce.reproduce(args.out, quick=args.quick, seed=args.seed)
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
        raise ValueError(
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
    import math

    from excavator_jax import demos, fileio, scenarios, teleop
    from excavator_jax.env import default_env

    if not (math.isfinite(args.overview) and args.overview >= 0):
        raise ValueError(
            f"--overview: expected a non-negative number of seconds, got {args.overview}"
        )
    if not (math.isfinite(args.dead_zone) and 0 <= args.dead_zone < 1):
        raise ValueError(f"--dead-zone: expected a value in [0, 1), got {args.dead_zone}")
    fileio.check_writable(args.out)
    exists = os.path.exists(args.out)
    if exists and not args.append:
        raise ValueError(f"--out: {args.out} exists (pass --append to add the episode to it)")
    batch = scenarios.load_scenarios(args.scenarios)
    if args.index >= len(batch):
        raise ValueError(f"--index: {args.index} is out of range for {len(batch)} scenarios")
    old = demos.load_demos(args.out) if exists else None
    if not teleop.has_display():
        raise ValueError(
            "teleop: no display found (set DISPLAY, or run on a machine with a screen)"
        )
    env = default_env()
    if old is not None and old.actions.shape[1] != env.config.max_decisions:
        raise ValueError(
            f"--append: {args.out} has {old.actions.shape[1]} decisions per episode, "
            f"expected {env.config.max_decisions}"
        )
    meta = {"scenarios": os.path.basename(args.scenarios), "index": args.index}
    recorded = teleop.run_viewer(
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


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="excavator-jax", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("scenarios", help="draw LHS scenarios and save them as .npz")
    p.add_argument("--n", type=_positive_int, required=True, help="number of scenarios")
    p.add_argument("--seed", type=_seed, default=0, help="LHS seed (default 0)")
    p.add_argument("--out", required=True, help="output .npz file")
    p.set_defaults(func=_cmd_scenarios)

    from excavator_jax.policies import SPEC_HELP

    p = sub.add_parser("demos", help="record a policy's episodes as a demonstration set")
    p.add_argument("--scenarios", required=True, help="scenario .npz (excavator-jax scenarios)")
    p.add_argument("--policy", required=True, help=f"policy spec: {SPEC_HELP}")
    p.add_argument("--seed", type=_seed, default=0, help="seed of the episodes (default 0)")
    p.add_argument(
        "--styles",
        type=_positive_int,
        default=None,
        help="with --policy expert: K distinct demonstrator styles across the scenarios",
    )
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
    p.add_argument("--greedy", action="store_true", help="IRL/BC act by argmax instead of sampling")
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
        help="drive one scenario from the keyboard or a gamepad and record it as demos",
        description=textwrap.fill(
            "Opens a window on one scenario: --overview seconds of overhead view (keys pressed "
            "then are held from the first decision), then one decision per decision_dt of wall "
            "time with the held action until the episode ends (success, collision or timeout), "
            "recorded as a demonstration episode. A key stays held until another action key or "
            "Space replaces it; a gamepad stick holds its action while pushed and no-op once "
            "centred; the latest input wins. The window shows the held action, the decisions "
            "and time left, the clearance to the nearest obstacle, and the outcome for "
            "two seconds at the end. Exit status 0 after a recorded or an aborted episode (one "
            "line on standard output either way). Needs a display."
        )
        + "\n\nkeys:\n"
        + teleop.keys_help()
        + "\n\ngamepad:\n"
        + teleop.gamepad_help()
        + "\n\nmouse (after the overview): drag to rotate the camera, right drag to pan, wheel "
        "to zoom",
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
    p.add_argument(
        "--overview",
        type=float,
        default=teleop.OVERHEAD_SECONDS,
        metavar="SECONDS",
        help=f"seconds of overhead view before control starts (default {teleop.OVERHEAD_SECONDS:g})",
    )
    p.add_argument(
        "--dead-zone",
        type=float,
        default=teleop.GAMEPAD_DEAD_ZONE,
        help=f"gamepad stick deflection ignored, in [0, 1) (default {teleop.GAMEPAD_DEAD_ZONE:g})",
    )
    p.set_defaults(func=_cmd_teleop)
    return parser


def _use_host_cores() -> None:
    """Give JAX one CPU device per core (before its backend starts), so that evaluations and
    demos run one episode pool per core (``demos.ChunkRunner``); results are the same on any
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
    except (UsageError, ValueError, OSError) as err:
        print(f"error: {err}".replace("\n", " "), file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
