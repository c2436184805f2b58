"""The ``excavator-jax`` command line: parse, validate, call the library, write files.

Every subcommand is a thin wrapper (``excavator_jax.apps.commands``) over a function one import
away. Bad input (a missing or corrupt file, a value out of range, an unwritable output folder)
ends the command with one line on standard error and exit status 2, before any output file is
written.
"""

from __future__ import annotations

import argparse
import os
import sys
import textwrap
import traceback

from excavator_jax.apps import commands, supervise
from excavator_jax.apps.arguments import Parser as _Parser
from excavator_jax.apps.arguments import index as _index
from excavator_jax.apps.arguments import int_at_least, names_from, positive_float
from excavator_jax.apps.arguments import positive_int as _positive_int
from excavator_jax.apps.arguments import seed as _seed
from excavator_jax.apps.teleop import keys as teleop_keys
from excavator_jax.core import processes
from excavator_jax.core.devices import use_host_cores as _use_host_cores
from excavator_jax.core.errors import InputError, UsageError
from excavator_jax.core.names import (
    BENCH_COMPARISONS,
    DECODINGS,
    DYNAMICS,
    GAMEPAD_DEAD_ZONE,
    LOOKAHEADS,
    MASKS,
    MODULE_NAMES,
    OVERHEAD_SECONDS,
    SPEC_HELP,
)
from excavator_jax.core.processes import LostProcess

__all__ = ["UsageError", "build_parser", "main"]


def _add_mask(parser, default: str) -> None:
    parser.add_argument(
        "--mask",
        choices=MASKS,
        default=None,
        help="action-mask variant: oracle (joint limits and every collider), no_rover, "
        "no_obstacles (rock and rover left to the agent), limits (joint ranges only); "
        f"default {default}",
    )


def _add_dynamics(parser, default: str | None = "servo", note: str = "") -> None:
    parser.add_argument(
        "--dynamics",
        choices=DYNAMICS,
        default=default,
        help="the machine: servo (the paper's: the arm moves at the commanded speed) or "
        "hydraulic (gravity, valve lag, flow and pressure limits, the scenario's payload); "
        f"default {default or note}",
    )


def _add_modules(parser) -> None:
    parser.add_argument(
        "--modules",
        default=None,
        metavar="NAME,NAME,...",
        help=f"the reward's modules by name, of {', '.join(MODULE_NAMES)}; default: the "
        "paper's two (obstacle_avoidance,targeted_placement)",
    )


def _add_processes(parser) -> None:
    group = parser.add_argument_group(
        "many processes",
        "start the same command once per process (jax.distributed; on a Slurm, Open MPI or "
        "Kubernetes job the three are read from the job's environment): each runs its share, "
        "process 0 writes the outputs; see docs/distributed.md",
    )
    group.add_argument(
        "--coordinator",
        default=None,
        metavar="HOST:PORT",
        help="process 0's address and a free port",
    )
    group.add_argument(
        "--num-processes", type=_positive_int, default=None, help="how many processes run it"
    )
    group.add_argument(
        "--process-id", type=int, default=None, metavar="I", help="this process, 0 .. N-1"
    )


def _teleop_description() -> str:
    """``teleop --help``'s description, with the key and gamepad bindings."""
    return (
        textwrap.fill(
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
        + teleop_keys.keys_help()
        + "\n\ngamepad:\n"
        + teleop_keys.gamepad_help()
        + "\n\nmouse (after the overview): drag to rotate the camera, right drag to pan, wheel "
        "to zoom"
    )


#: The top-level help's first line: what the library does.
DESCRIPTION = (
    "Simulate a lunar excavator, fit modular inverse RL to demonstrations, evaluate agents."
)

#: The top-level help's last lines: the workflows people run.
EPILOG = """\
workflows:
  reproduce the paper (results.json, report.md, figures):
    excavator-jax reproduce --out results
  your own pipeline, step by step:
    excavator-jax scenarios --n 40 --seed 0 --out train.npz
    excavator-jax scenarios --n 1000 --seed 1 --out test.npz
    excavator-jax demos --scenarios train.npz --policy expert --styles 3 --out demos.npz
    excavator-jax fit --demos demos.npz --out fit.json
    excavator-jax evaluate --policy irl:fit.json --scenarios test.npz --out eval.json
  test the paper's claims over seeds, decodings and masks (study.json, study.md):
    excavator-jax study --out study

'excavator-jax COMMAND --help' lists a command's options and their defaults."""


def _scenarios(sub) -> None:
    p = sub.add_parser("scenarios", help="draw LHS scenarios and save them as .npz")
    p.add_argument("--n", type=_positive_int, required=True, help="number of scenarios")
    p.add_argument("--seed", type=_seed, default=0, help="LHS seed")
    p.add_argument("--out", required=True, help="output .npz file")
    p.set_defaults(func=commands.cmd_scenarios)


def _demos(sub) -> None:
    p = sub.add_parser("demos", help="record a policy's episodes as a demonstration set")
    p.add_argument("--scenarios", required=True, help="scenario .npz (excavator-jax scenarios)")
    p.add_argument("--policy", required=True, help=f"policy spec: {SPEC_HELP}")
    p.add_argument("--seed", type=_seed, default=0, help="seed of the episodes")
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
    _add_dynamics(p)
    p.add_argument("--out", required=True, help="output demonstration .npz")
    p.set_defaults(func=commands.cmd_demos)


def _fit(sub) -> None:
    p = sub.add_parser("fit", help="fit the modular-IRL posterior to demonstrations with NUTS")
    p.add_argument("--demos", required=True, help="demonstration .npz (excavator-jax demos)")
    p.add_argument(
        "--out", required=True, help="output fit .json (FIT_draws.npz, FIT.nc, traces beside it)"
    )
    p.add_argument("--chains", type=_positive_int, default=4, help="independent NUTS chains")
    p.add_argument(
        "--warmup",
        type=_positive_int,
        default=200,
        help="warm-up iterations per chain, after each chain's mode search",
    )
    p.add_argument("--samples", type=_positive_int, default=1000, help="draws kept per chain")
    p.add_argument("--seed", type=_seed, default=0, help="seed of the starts and the chains")
    p.add_argument(
        "--fix-eta",
        type=positive_float("temperature"),
        default=None,
        metavar="VALUE",
        help="fix eta at VALUE instead of sampling it (eta is sampled with r and gamma by "
        "default; 0.1 was the old default)",
    )
    _add_modules(p)
    p.add_argument(
        "--spatial-step",
        type=int_at_least(0, "lookahead step"),
        default=None,
        help="lookahead step of the spatial distances (default: the end of the lookahead, 8); "
        "recorded in the fit, and its agent acts with it",
    )
    p.add_argument(
        "--lookahead",
        choices=LOOKAHEADS,
        default="kinematic",
        help="how each action's future is rolled: kinematic (at the commanded speed) or "
        "dynamic (mjx.step through the machine's dynamics); recorded in the fit, and its agent "
        "acts with it (default kinematic)",
    )
    _add_dynamics(p, None, "the machine the demonstrations were recorded on")
    p.set_defaults(func=commands.cmd_fit)


def _evaluate(sub) -> None:
    p = sub.add_parser("evaluate", help="evaluate a policy on scenarios (vmapped, chunked)")
    p.add_argument("--policy", required=True, help=f"policy spec: {SPEC_HELP}")
    p.add_argument("--scenarios", required=True, help="scenario .npz")
    p.add_argument("--out", required=True, help="output .json (per-episode CSV beside it)")
    p.add_argument("--seed", type=_seed, default=0, help="seed of the episodes")
    p.add_argument(
        "--chunk-size",
        type=_positive_int,
        default=4096,  # evaluation.CHUNK_SIZE (imported lazily: JAX starts after the devices)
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
    _add_dynamics(p)
    _add_processes(p)
    p.set_defaults(func=commands.cmd_evaluate)


def _train_bc(sub) -> None:
    p = sub.add_parser("train-bc", help="train the behaviour-cloning baseline (grid search)")
    p.add_argument("--demos", required=True, help="demonstration .npz")
    p.add_argument("--out", required=True, help="checkpoint folder (policy spec bc:DIR)")
    p.add_argument(
        "--grid",
        choices=("paper", "quick", "none"),
        default="paper",
        help="paper: the 81-configuration grid; quick: 4 configurations; none: the paper's choice",
    )
    p.add_argument("--seed", type=_seed, default=0, help="seed of the training")
    p.set_defaults(func=commands.cmd_train_bc)


def _reproduce(sub) -> None:
    p = sub.add_parser("reproduce", help="the paper's protocol end to end, with a report")
    p.add_argument("--out", default="results", help="output folder")
    p.add_argument("--quick", action="store_true", help="smaller counts, same stages and outputs")
    p.add_argument("--seed", type=_seed, default=0, help="seed of every stage")
    _add_mask(p, "oracle (the demonstrations are always recorded under oracle)")
    _add_modules(p)
    _add_dynamics(p)
    p.set_defaults(func=commands.cmd_reproduce)


def _study(sub) -> None:
    p = sub.add_parser(
        "study", help="test the paper's claims over seeds, decodings, masks: verdicts"
    )
    p.add_argument("--out", default="study", help="output folder")
    p.add_argument("--quick", action="store_true", help="small sizes, same stages and outputs")
    p.add_argument(
        "--seeds", type=_positive_int, default=None, help="pipeline seeds (default 5; quick 2)"
    )
    p.add_argument("--seed", type=_seed, default=0, help="the first pipeline seed")
    p.add_argument(
        "--episodes",
        type=_positive_int,
        default=None,
        help="held-out LHS episodes every agent plays (default 1000; quick 24)",
    )
    p.add_argument(
        "--mask",
        default=None,
        help="comma-separated mask variants to evaluate (default: all of oracle, no_rover, "
        "no_obstacles, limits)",
    )
    p.add_argument(
        "--no-human",
        action="store_true",
        help="leave out the human-like operator as a second data source (its fits and agents)",
    )
    _add_dynamics(p)
    _add_processes(p)
    p.set_defaults(func=commands.cmd_study)


def _calibrate(sub) -> None:
    p = sub.add_parser(
        "calibrate",
        help="calibrate the fit by simulation: draw θ, demonstrate, fit back",
    )
    p.add_argument(
        "--n", type=_positive_int, default=100, help="parameter sets drawn (one fit each)"
    )
    p.add_argument(
        "--episodes",
        type=_positive_int,
        default=10,
        help="demonstration episodes per parameter set",
    )
    p.add_argument("--seed", type=_seed, default=0, help="seed of θ, episodes and fits")
    p.add_argument(
        "--out",
        default="calibrate.json",
        help="output .json (rank histograms _ranks.png beside it)",
    )
    _add_processes(p)
    p.set_defaults(func=commands.cmd_calibrate)


def _bench(sub) -> None:
    p = sub.add_parser("bench", help="time the library against native MuJoCo and NumPyro peers")
    p.add_argument("--out", default="bench.json", help="output .json (scaling plot beside it)")
    p.add_argument("--quick", action="store_true", help="tiny sizes, same stages and outputs")
    p.add_argument("--seed", type=_seed, default=0, help="seed of the scenarios and samplers")
    p.add_argument(
        "--episodes", type=_positive_int, default=None, help="episodes of eval_irl (default 1000)"
    )
    p.add_argument(
        "--only",
        type=names_from(BENCH_COMPARISONS, "comparison"),
        default=None,
        metavar="NAME[,NAME]",
        help="run only these comparisons: eval_irl, nuts (both log densities), env, scaling "
        "(default: all)",
    )
    p.set_defaults(func=commands.cmd_bench)


def _teleop(sub) -> None:
    p = sub.add_parser(
        "teleop",
        help="drive one scenario by keyboard or gamepad and record it as demos",
        description=_teleop_description(),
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
        default=OVERHEAD_SECONDS,
        metavar="SECONDS",
        help=f"seconds of overhead view before control starts (default {OVERHEAD_SECONDS:g})",
    )
    p.add_argument(
        "--dead-zone",
        type=float,
        default=GAMEPAD_DEAD_ZONE,
        help=f"gamepad stick deflection ignored, in [0, 1) (default {GAMEPAD_DEAD_ZONE:g})",
    )
    _add_dynamics(p)
    p.set_defaults(func=commands.cmd_teleop)


#: The subcommands, in the order of a pipeline and of ``--help``.
SUBCOMMANDS = (
    _scenarios,
    _demos,
    _fit,
    _evaluate,
    _train_bc,
    _reproduce,
    _study,
    _calibrate,
    _bench,
    _teleop,
)


def build_parser() -> argparse.ArgumentParser:
    """The ``excavator-jax`` parser: one sub-parser per command (it imports no JAX)."""
    parser = _Parser(prog="excavator-jax", description=DESCRIPTION, epilog=EPILOG)
    sub = parser.add_subparsers(
        dest="command", required=True, parser_class=_Parser, title="commands", metavar="COMMAND"
    )
    for add in SUBCOMMANDS:
        add(sub)
    return parser


def _watched_or_joined(args, argv: list[str]) -> int | None:
    """A command of many processes: the exit status of its watched child (in the process the
    user started, ``apps.supervise``), or None to run it here (joined to the others, in the
    child; or a single process)."""
    if not hasattr(args, "num_processes"):
        return None
    processes.check_flags(args.coordinator, args.num_processes, args.process_id)
    if os.environ.get(supervise.CHILD) == "1":
        if processes.connect(args.coordinator, args.num_processes, args.process_id).count > 1:
            sys.stderr.buffer.write(supervise.JOINED)
            sys.stderr.flush()
        return None
    count, index, coordinator = args.num_processes, args.process_id, args.coordinator
    if count is None and (found := processes.detected()) is not None:
        coordinator, count, index = found
    if count is None or count == 1:
        return None
    return supervise.run_watched(
        argv, f"process {index} of {count}", processes.unjoined(coordinator, count, index)
    )


def _print_error(message) -> None:
    """``error: MESSAGE`` on one line of standard error, after closing the progress bars that
    the error left open, so that the line starts on a line of its own."""
    if "tqdm" in sys.modules:
        from tqdm.std import tqdm

        for bar in list(getattr(tqdm, "_instances", ())):
            bar.close()
    print(f"error: {message}".replace("\n", " "), file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``excavator-jax`` console script; returns the exit status."""
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    argv = sys.argv[1:] if argv is None else list(argv)
    status, joined = 0, False
    try:
        # First: once JAX's backend starts, its device count is fixed. (The parser imports no
        # JAX, so ``--help`` and usage errors answer at once.)
        _use_host_cores()
        args = build_parser().parse_args(argv)
        if (watched := _watched_or_joined(args, argv)) is not None:
            return watched
        joined = os.environ.get(supervise.CHILD) == "1"
        from excavator_jax.core.cache import enable_compilation_cache

        enable_compilation_cache()
        args.func(args)
    except (UsageError, InputError) as err:
        _print_error(err)
        status = 2
    except KeyboardInterrupt:
        _print_error("interrupted")
        status = 130
    except LostProcess as err:
        _print_error(err)
        status = 1
    except BaseException:
        if not joined:
            raise
        traceback.print_exc()  # a bug: its traceback, then out at once, as below
        status = 1
    if joined and status:
        # A process of a run that stops on an error leaves at once: JAX's exit would wait for
        # the others at its shutdown barrier, and they learn of it from its missing heartbeats.
        sys.stderr.flush()
        os._exit(status)
    return status


if __name__ == "__main__":
    sys.exit(main())
