"""The command line end to end, on small sizes (in-process: the compiled functions are shared)."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from excavator_jax.apps.cli import main
from excavator_jax.irl.inference.netcdf import read_draws


@pytest.mark.slow
def test_scenarios_demos_fit(tmp_path, capsys):
    s, d, f = (str(tmp_path / n) for n in ("s.npz", "d.npz", "fit.json"))
    assert main(["scenarios", "--n", "3", "--seed", "4", "--out", s]) == 0
    assert main(["demos", "--scenarios", s, "--policy", "random", "--seed", "1", "--out", d]) == 0
    assert (
        main(
            [
                "fit",
                "--demos",
                d,
                "--out",
                f,
                "--chains",
                "2",
                "--warmup",
                "100",
                "--samples",
                "100",
            ]
        )
        == 0
    )
    record = json.loads(open(f).read())
    assert list(record) == [
        "modules",
        "params",
        "posterior",
        "diagnostics",
        "timing_s",
        "data",
        "dynamics",
        "draws_file",
        "netcdf_file",
    ]
    assert (record["draws_file"], record["netcdf_file"]) == ("fit_draws.npz", "fit.nc")
    draws = read_draws(str(tmp_path / "fit.nc"))
    with np.load(tmp_path / "fit_draws.npz") as npz:
        for name in ("r", "gamma", "eta"):
            np.testing.assert_array_equal(npz[name], draws[name])
    assert draws["r"].shape == draws["gamma"].shape == (2, 100, 2)
    assert draws["eta"].shape == (2, 100)
    np.testing.assert_allclose(draws["r"].mean((0, 1)), record["posterior"]["r"]["mean"])
    assert set(record["diagnostics"]) >= {
        "rhat_max",
        "ess_bulk_min",
        "divergences",
        "chains",
        "warmup",
        "samples",
    }
    assert set(record["timing_s"]) == {
        "features",
        "compile",
        "warmup",
        "draws",
        "sampling",
        "total",
    }
    assert record["data"]["episodes"] == 3
    assert os.path.exists(str(tmp_path / "fit_traces.png"))
    # The fit is a policy spec.
    d2 = str(tmp_path / "d2.npz")
    assert main(["demos", "--scenarios", s, "--policy", f"irl:{f}", "--out", d2]) == 0
    # Posterior-predictive evaluation: 4 draws on each of the 3 scenarios, one row per run.
    e = str(tmp_path / "e.json")
    argv = ["evaluate", "--policy", f"irl:{f}", "--scenarios", s, "--out", e, "--draws", "4"]
    assert main(argv) == 0
    summary = json.loads(open(e).read())
    assert summary["decoding"] == "sample" and summary["n_episodes"] == 12
    assert summary["draws"]["n"] == 4
    assert set(summary["draws"]["success_rate"]) == {"mean", "sd", "q05", "q95"}
    rows = open(str(tmp_path / "e_episodes.csv")).read().splitlines()
    assert rows[0].startswith("episode,draw,success")
    assert [r.split(",")[:2] for r in rows[1:6]] == [
        ["0", "0"],
        ["0", "1"],
        ["0", "2"],
        ["0", "3"],
        ["1", "0"],
    ]


@pytest.mark.slow
def test_fit_with_named_modules_round_trips_through_the_fit_json(tmp_path, capsys, monkeypatch):
    from excavator_jax.agents.policy import num_contexts
    from excavator_jax.irl.inference import theta_from_json
    from excavator_jax.irl.modules import modules_by_name
    from excavator_jax.runs import evaluation, registry
    from excavator_jax.sim.env import default_env

    s, d, f = (str(tmp_path / n) for n in ("s.npz", "d.npz", "fit.json"))
    assert main(["scenarios", "--n", "2", "--seed", "4", "--out", s]) == 0
    assert main(["demos", "--scenarios", s, "--policy", "random", "--out", d]) == 0
    names = "obstacle_avoidance,targeted_placement,joint_limits,progress"
    argv = ["fit", "--demos", d, "--out", f, "--modules", names, "--spatial-step", "2"]
    assert main([*argv, "--chains", "1", "--warmup", "50", "--samples", "50"]) == 0
    record = json.loads(open(f).read())
    assert [m["name"] for m in record["modules"]] == names.split(",")
    assert len(record["params"]["r"]) == len(record["params"]["gamma"]) == 4
    assert record["data"]["lookahead"] == {
        "horizon": 8,
        "spatial_step": 2,
        "arrival_cap": 150.0,
        "contact_margin": 0.0,
        "rollout": "kinematic",
    }
    assert record["dynamics"] == "servo"
    _, modules = theta_from_json(record)
    assert modules == modules_by_name(names)
    agent = registry.policy_from_spec(f"irl:{f}", default_env())
    assert agent.act_fn.modules == modules  # the agent acts with the fit's modules ...
    assert agent.act_fn.lookahead.spatial_step == 2  # ... and its lookahead
    # So does the agent of its posterior draws (evaluate --draws): the evaluator is stopped
    # once it has the agent, before it compiles anything.
    seen = {}

    class Stop(Exception):
        pass

    def capture(policy, *args, **kwargs):
        seen["policy"] = policy
        raise Stop

    monkeypatch.setattr(evaluation, "evaluate_contexts", capture)
    e = str(tmp_path / "e.json")
    with pytest.raises(Stop):
        main(["evaluate", "--policy", f"irl:{f}", "--scenarios", s, "--out", e, "--draws", "2"])
    assert seen["policy"].act_fn.modules == modules
    assert seen["policy"].act_fn.lookahead.spatial_step == 2
    assert num_contexts(seen["policy"]) == 2 and not os.path.exists(e)


def test_an_unknown_module_exits_2_naming_the_known_ones(tmp_path, capsys):
    argv = ["fit", "--demos", str(tmp_path / "d.npz"), "--out", str(tmp_path / "x.json")]
    assert main([*argv, "--modules", "targeted_placement,bogus"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown module 'bogus'" in err
    for name in ("obstacle_avoidance", "targeted_placement", "joint_limits", "body", "progress"):
        assert name in err
    assert not os.path.exists(tmp_path / "x.json")
    assert main([*argv, "--spatial-step", "9"]) == 2
    assert "spatial_step" in capsys.readouterr().err
    assert main(["reproduce", "--quick", "--out", str(tmp_path / "r"), "--modules", "x"]) == 2
    assert "known modules are" in capsys.readouterr().err
    assert not os.path.exists(tmp_path / "r" / "results.json")


@pytest.mark.parametrize(
    "argv",
    [
        ["scenarios", "--n", "0", "--out", "{tmp}/x.npz"],
        ["scenarios", "--n", "3", "--out", "{tmp}/missing/x.npz"],
        ["scenarios", "--n", "three", "--out", "{tmp}/x.npz"],
        ["demos", "--scenarios", "{tmp}/absent.npz", "--policy", "random", "--out", "{tmp}/x.npz"],
        ["demos", "--scenarios", "{tmp}/garbage.npz", "--policy", "random", "--out", "{tmp}/x.npz"],
        ["demos", "--scenarios", "{tmp}/ok.npz", "--policy", "bogus", "--out", "{tmp}/x.npz"],
        [
            "demos",
            "--scenarios",
            "{tmp}/ok.npz",
            "--policy",
            "random",
            "--styles",
            "2",
            "--out",
            "{tmp}/x.npz",
        ],
        ["fit", "--demos", "{tmp}/garbage.npz", "--out", "{tmp}/x.json"],
        [
            "evaluate",
            "--policy",
            "random",
            "--scenarios",
            "{tmp}/ok.npz",
            "--out",
            "{tmp}/x.json",
            "--decoding",
            "argmax",
        ],
        [
            "evaluate",
            "--policy",
            "random",
            "--scenarios",
            "{tmp}/ok.npz",
            "--out",
            "{tmp}/x.json",
            "--decoding",
            "greedy",
        ],
        [
            "evaluate",
            "--policy",
            "random",
            "--scenarios",
            "{tmp}/ok.npz",
            "--out",
            "{tmp}/x.json",
            "--draws",
            "4",
        ],
        [
            "evaluate",
            "--policy",
            "random",
            "--scenarios",
            "{tmp}/ok.npz",
            "--out",
            "{tmp}/x.json",
            "--greedy",
            "--decoding",
            "sample",
        ],
        ["nonexistent-command"],
        [
            "evaluate",
            "--policy",
            "random",
            "--scenarios",
            "{tmp}/ok.npz",
            "--out",
            "{tmp}/x.json",
            "--dynamics",
            "pneumatic",
        ],
        ["fit", "--demos", "{tmp}/ok.npz", "--out", "{tmp}/x.json", "--lookahead", "exact"],
        ["fit", "--demos", "{tmp}/ok.npz", "--out", "{tmp}/x.json", "--fix-eta", "-0.1"],
        ["fit", "--demos", "{tmp}/ok.npz", "--out", "{tmp}/x.json", "--fix-eta", "nan"],
        ["fit", "--demos", "{tmp}/ok.npz", "--out", "{tmp}/x.json", "--fix-eta", "warm"],
        ["calibrate", "--n", "0", "--out", "{tmp}/x.json"],
        ["calibrate", "--episodes", "ten", "--out", "{tmp}/x.json"],
        ["calibrate", "--seed", "-1", "--out", "{tmp}/x.json"],
        ["calibrate", "--n", "2", "--out", "{tmp}/missing/x.json"],
        ["bench", "--only", "nuts,warp", "--out", "{tmp}/x.json"],
        ["bench", "--only", "", "--out", "{tmp}/x.json"],
    ],
)
def test_bad_input_one_line_exit_2_no_output(tmp_path, capsys, argv):
    (tmp_path / "garbage.npz").write_bytes(b"garbage")
    if "{tmp}/ok.npz" in argv:
        assert main(["scenarios", "--n", "2", "--out", str(tmp_path / "ok.npz")]) == 0
        capsys.readouterr()
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("error:")
    assert "Traceback" not in err
    assert not os.path.exists(tmp_path / "x.npz") and not os.path.exists(tmp_path / "x.json")


def test_a_bug_is_not_reported_as_bad_input(monkeypatch, tmp_path):
    """Only ``InputError`` (and usage errors) become the one-line exit 2: anything else is a bug
    of the library and keeps its traceback."""
    from excavator_jax.sim import scenarios

    def broken(*args, **kwargs):
        raise ValueError("an internal inconsistency")

    monkeypatch.setattr(scenarios, "sample_scenarios", broken)
    with pytest.raises(ValueError, match="internal inconsistency"):
        main(["scenarios", "--n", "2", "--out", str(tmp_path / "x.npz")])


@pytest.mark.slow
def test_command_line_gives_jax_one_cpu_device_per_core_or_as_asked(tmp_path):
    script = (
        "from excavator_jax.apps.cli import _use_host_cores; _use_host_cores(); "
        "import jax; print(len(jax.devices('cpu')))"
    )
    env = lambda count: dict(os.environ, EXCAVATOR_JAX_CPU_DEVICES=count)
    run = lambda *args, count: subprocess.run(
        [sys.executable, *args], capture_output=True, text=True, env=env(count)
    )
    assert run("-c", script, count="3").stdout.strip() == "3"
    assert run("-c", script, count="1").stdout.strip() == "1"
    # JAX's own variable (a command line's child inherits the one its parent set) counts only
    # where the library's is not set.
    for library, expected in (("1", "1"), (None, "3")):
        child = dict(os.environ, JAX_NUM_CPU_DEVICES="3")
        child.pop("EXCAVATOR_JAX_CPU_DEVICES", None)
        if library is not None:
            child["EXCAVATOR_JAX_CPU_DEVICES"] = library
        done = subprocess.run(
            [sys.executable, "-c", script], capture_output=True, text=True, env=child
        )
        assert done.stdout.strip() == expected, done.stderr[-2000:]
    # Through ``main`` in a script that imported JAX first: the count goes through
    # ``jax.config`` (JAX has read its environment already), before the backend starts.
    through_main = (
        "import sys, jax; from excavator_jax.apps import cli, commands; "
        "commands.cmd_scenarios = lambda args: print(len(jax.devices('cpu'))); "
        f"sys.exit(cli.main(['scenarios', '--n', '1', '--out', {str(tmp_path / 'm.npz')!r}]))"
    )
    assert run("-c", through_main, count="2").stdout.strip() == "2"
    out = str(tmp_path / "s.npz")
    bad = run("-m", "excavator_jax.apps.cli", "scenarios", "--n", "1", "--out", out, count="many")
    assert bad.returncode == 2 and not os.path.exists(out)
    assert bad.stderr.count("\n") == 1 and "EXCAVATOR_JAX_CPU_DEVICES" in bad.stderr


def test_help_and_usage_errors_answer_without_importing_jax(tmp_path):
    """The parser is built from ``excavator_jax.core.names`` alone and a command checks its output
    path first: ``--help`` (``teleop``'s with its bindings, from ``teleop_keys``), a usage error
    and a missing output folder end the command before JAX (seconds of imports) is loaded."""
    script = (
        "import sys; from excavator_jax.apps.cli import main\n"
        "try:\n    status = main(sys.argv[1:])\n"
        "except SystemExit as done:  # argparse's --help\n    status = done.code\n"
        "heavy = sorted({m.split('.')[0] for m in sys.modules} & {'jax', 'mujoco', 'flax'})\n"
        "print('imported:', heavy); sys.exit(status)"
    )
    run = lambda *argv: subprocess.run(
        [sys.executable, "-c", script, *argv], capture_output=True, text=True
    )
    bad = run("fit", "--demos", "d.npz")
    assert bad.returncode == 2 and "imported: []" in bad.stdout
    assert bad.stderr.count("\n") == 1 and "--out" in bad.stderr
    missing = str(tmp_path / "missing" / "s.npz")
    commands = (  # every command that writes, with its other required arguments
        ["scenarios", "--n", "2"],
        ["demos", "--scenarios", "s", "--policy", "random"],
        ["fit", "--demos", "d"],
        ["calibrate"],
        ["evaluate", "--policy", "random", "--scenarios", "s"],
        ["train-bc", "--demos", "d"],
        ["reproduce", "--quick"],
        ["study", "--quick"],
        ["bench", "--quick"],
        ["teleop", "--scenarios", "s", "--index", "0"],
    )
    for argv in commands:
        bad = run(*argv, "--out", missing)
        assert bad.returncode == 2 and "imported: []" in bad.stdout
        assert bad.stderr.count("\n") == 1 and "does not exist" in bad.stderr
    assert not os.path.exists(tmp_path / "missing")
    helped = run("--help")
    assert helped.returncode == 0 and "teleop" in helped.stdout and not helped.stderr
    assert "imported: []" in helped.stdout
    teleop_help = run("teleop", "--help")
    assert teleop_help.returncode == 0 and "imported: []" in teleop_help.stdout
    assert "swing_left" in teleop_help.stdout and "Backspace" in teleop_help.stdout
    assert "left stick x" in teleop_help.stdout and "(default 5)" in teleop_help.stdout


def test_the_parser_s_names_are_the_library_s():
    import inspect

    from excavator_jax.agents import policy
    from excavator_jax.apps.teleop import session, window
    from excavator_jax.core import names
    from excavator_jax.runs import registry
    from excavator_jax.sim import config, env
    from excavator_jax.studies.bench import suite

    assert config.MASKS is names.MASKS and policy.DECODINGS is names.DECODINGS
    assert env.ACTIONS is names.ACTIONS
    assert registry.SPEC_HELP is names.SPEC_HELP  # and modules: test_modules.py
    assert suite.COMPARISONS is names.BENCH_COMPARISONS
    # The teleop defaults the parser shows are the session's and the window's.
    for run in (session.run_viewer, window.run_window):
        defaults = inspect.signature(run).parameters
        assert (defaults["overhead_s"].default, defaults["dead_zone"].default) == (
            names.OVERHEAD_SECONDS,
            names.GAMEPAD_DEAD_ZONE,
        )


@pytest.mark.slow
def test_fit_fixes_eta_only_when_asked(tmp_path, capsys, still_demos):
    """``fit`` samples eta by default; ``--fix-eta VALUE`` fixes it, as the old default did."""
    from excavator_jax.runs import demos

    d = str(tmp_path / "d.npz")
    demos.save_demos(d, still_demos)
    # The sizes of test_scenarios_demos_fit and the quick study (the same bucket): the sampled
    # fit runs their compiled programs.
    small = ["--chains", "2", "--warmup", "100", "--samples", "100", "--seed", "2"]
    records = {}
    for name, extra in (("sampled", []), ("fixed", ["--fix-eta", "0.25"])):
        out = str(tmp_path / f"{name}.json")
        assert main(["fit", "--demos", d, "--out", out, *small, *extra]) == 0
        records[name] = json.loads(open(out).read())
    assert "eta" in records["sampled"]["posterior"]
    assert records["sampled"]["diagnostics"]["coordinates"] == "contrast"
    fixed = records["fixed"]
    assert "eta" not in fixed["posterior"] and fixed["params"]["eta"] == 0.25
    assert fixed["diagnostics"]["coordinates"] == "logit"
    draws = read_draws(str(tmp_path / "fixed.nc"))
    assert np.all(draws["eta"] == 0.25)
    assert "wrote" in capsys.readouterr().out


def test_every_help_line_shows_its_default():
    """An option's help line says its default, or that it is required; one whose default is
    ``None`` (chosen at run time, or absent) says nothing rather than "default: none"."""
    from excavator_jax.apps.arguments import DefaultsHelpFormatter
    from excavator_jax.apps.cli import build_parser

    parser = build_parser()
    commands = parser._subparsers._group_actions[0].choices
    assert {"fit", "calibrate", "bench"} <= set(commands)
    for name, sub in commands.items():
        formatter = DefaultsHelpFormatter(name)
        for action in sub._actions:
            if action.dest == "help":
                continue
            text = formatter._get_help_string(action)
            assert action.help, (name, action.dest)  # no help: argparse shows no line at all
            assert "default: none" not in text, (name, action.dest, text)
            if action.default is not None:
                assert "default" in text or "(required)" in text, (name, action.dest, text)
        assert "default: none" not in sub.format_help(), name
    fit_help = commands["fit"].format_help()
    assert "(default: 200)" in fit_help and "--fix-eta VALUE" in fit_help
    assert "--sample-eta" not in fit_help
    from excavator_jax.runs.evaluation import CHUNK_SIZE

    evaluate = {a.dest: a.default for a in commands["evaluate"]._actions}
    assert evaluate["chunk_size"] == CHUNK_SIZE  # the command line runs evaluate's default


def test_the_top_level_help_lists_the_commands_and_runnable_workflows():
    import shlex

    from excavator_jax.apps.cli import DESCRIPTION, EPILOG, build_parser

    parser = build_parser()
    text = parser.format_help()
    commands = parser._subparsers._group_actions[0].choices
    lines = text.splitlines()
    assert "default" not in text.split("workflows:")[0]
    for name in commands:  # one line each, the name first
        assert any(line.split()[:1] == [name] for line in lines), name
    assert DESCRIPTION in text and "workflows:" in text
    examples = [
        line.strip() for line in EPILOG.splitlines() if line.strip().startswith("excavator-jax ")
    ]
    assert {shlex.split(e)[1] for e in examples} >= {"reproduce", "scenarios", "fit", "study"}
    for example in examples:  # every workflow shown parses as it is written
        args = parser.parse_args(shlex.split(example)[1:])
        assert args.command == shlex.split(example)[1]


@pytest.mark.slow
def test_dynamics_reaches_every_command_and_its_outputs(tmp_path, capsys, monkeypatch, still_demos):
    """``--dynamics hydraulic`` builds the hydraulic environment for ``demos``, ``fit`` and
    ``evaluate`` and reaches ``reproduce`` and ``study`` (each stopped before it compiles
    anything); ``evaluate`` on two episodes writes the machine into ``E.json``; ``fit
    --lookahead dynamic`` reaches the fit's lookahead."""
    from excavator_jax.runs import demos, fitting
    from excavator_jax.studies.reproduce import protocol as reproduce
    from excavator_jax.studies.study import protocol as study

    class Stop(Exception):
        pass

    seen = {}

    def capture(name, key):
        def stop(*args, **kwargs):
            value = kwargs[key]
            seen[name] = value if isinstance(value, str) else value.config.dynamics
            if name == "fit":
                seen["rollout"] = kwargs["lookahead"].rollout
            raise Stop

        return stop

    s, d = str(tmp_path / "s.npz"), str(tmp_path / "d.npz")
    assert main(["scenarios", "--n", "2", "--seed", "4", "--out", s]) == 0
    demos.save_demos(d, still_demos)
    monkeypatch.setattr(demos, "collect_demos", capture("demos", "env"))
    monkeypatch.setattr(fitting, "fit_demos", capture("fit", "env"))
    monkeypatch.setattr(reproduce, "reproduce", capture("reproduce", "dynamics"))
    monkeypatch.setattr(study, "run_study", capture("study", "dynamics"))
    hydraulic = ["--dynamics", "hydraulic"]
    for argv in (
        ["demos", "--scenarios", s, "--policy", "random", "--out", str(tmp_path / "x.npz")],
        ["fit", "--demos", d, "--out", str(tmp_path / "x.json"), "--lookahead", "dynamic"],
        ["reproduce", "--out", str(tmp_path / "r")],
        ["study", "--out", str(tmp_path / "st")],
    ):
        with pytest.raises(Stop):
            main(argv + hydraulic)
    assert seen == dict.fromkeys(("demos", "fit", "reproduce", "study"), "hydraulic") | {
        "rollout": "dynamic"
    }
    e = str(tmp_path / "e.json")
    argv = ["evaluate", "--policy", "random", "--scenarios", s, "--out", e, *hydraulic]
    assert main(argv) == 0
    assert json.loads(open(e).read())["dynamics"] == "hydraulic"
