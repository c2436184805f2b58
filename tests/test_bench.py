"""``excavator-jax bench``: the native peer agrees with the library, and the command's contract."""

import json
import math
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from excavator_jax.agents.modular import irl_policy
from excavator_jax.apps.cli import main
from excavator_jax.studies.bench import config, eval_irl, geometry, native

NUTS = {
    "blackjax_ess_per_s",
    "numpyro_ess_per_s",
    "ratio",
    "blackjax_rhat_max",
    "numpyro_rhat_max",
    "blackjax_s",
    "numpyro_s",
}
CONTRACT = {
    "eval_irl": {"jax_s", "native_s", "ratio", "pair_ratios", "jax_success", "native_success"},
    "nuts": NUTS,
    "nuts_fit": NUTS,
    "env": {"jax_steps_per_s", "native_steps_per_s", "ratio", "pair_ratios"},
    "scaling": None,
    "machine": None,
}


@pytest.fixture(scope="module")
def peer(env, scenarios):
    # Two threads while at least 4 of the 8 episodes run: the threaded path is tested too.
    heights = native.heightfields(env, scenarios)
    return native.make_native(env, scenarios, heights, nthread=2, per_thread=2)


def test_peer_steps_like_the_env(env, scenarios, reset_fn, step_fn, peer):
    """The same actions in give the same joint angles, masks, events and greedy choices out."""
    policy = irl_policy(env, config.THETA, greedy=True)
    theta = jax.tree.map(lambda c: c[0], policy.contexts)
    act = jax.jit(jax.vmap(lambda s: policy.act_fn(None, theta, s, jax.random.key(0))[0]))
    rng = np.random.default_rng(0)
    js, ns = reset_fn(scenarios), peer.reset()
    np.testing.assert_array_equal(np.asarray(js.allowed), ns.allowed)
    np.testing.assert_allclose(np.asarray(js.obs), ns.obs, atol=1e-4)
    for t in range(env.config.max_decisions):
        greedy = peer.greedy_actions(ns, config.THETA)
        active = ~ns.done
        np.testing.assert_array_equal(np.asarray(act(js))[active], greedy[active])
        # Every third decision a random allowed action, so the arm also goes where IRL would not.
        actions = peer.random_actions(ns, rng) if t % 3 == 2 else greedy
        js, ns = step_fn(js, jnp.asarray(actions)), peer.step(ns, actions)
        np.testing.assert_allclose(np.asarray(js.qpos), ns.qpos, atol=1e-4)
        np.testing.assert_array_equal(np.asarray(js.allowed), ns.allowed)
        np.testing.assert_array_equal(np.asarray(js.done), ns.done)
    for field in ("success", "collided", "timed_out", "collided_with", "t"):
        np.testing.assert_array_equal(np.asarray(getattr(js, field)), getattr(ns, field))
    np.testing.assert_allclose(np.asarray(js.path_length), ns.path_length, atol=1e-3)
    assert ns.done.all() and ns.success.any()


def test_the_peer_s_threads_change_nothing(env, scenarios, peer):
    """Slices on two threads (``peer``) and one call on one thread: the same episodes, bitwise."""
    alone = native.make_native(
        env, scenarios, native.heightfields(env, scenarios), nthread=2, per_thread=len(scenarios)
    )
    threaded, single = peer.evaluate(config.THETA), alone.evaluate(config.THETA)
    for name in threaded._fields:
        np.testing.assert_array_equal(getattr(threaded, name), getattr(single, name), name)
    assert threaded.done.all() and threaded.t.min() > 1  # every episode ran to its end


def test_peer_clearances_match_collision(env, scenarios):
    """Signed distances at random (often penetrating) poses: the peer's vs ``collision``'s."""
    g = geometry.geometry_of(env)
    rng = np.random.default_rng(1)
    n = len(scenarios)
    q = rng.uniform(g.lower, g.upper, size=(n, 64, 3)).astype(np.float32)
    times = np.full((n, 1), 3.0, np.float32)
    heights = native.heightfields(env, scenarios)
    sc = {k: np.asarray(getattr(scenarios, k)) for k in ("rock_xy", "rock_radius", "rover_xy")}
    sc.update({k: np.asarray(getattr(scenarios, k)) for k in ("rover_heading", "rover_speed")})
    sc.update(truck_xy=np.asarray(scenarios.truck_xy), truck_yaw=np.asarray(scenarios.truck_yaw))
    points = geometry.arm_points(q, g)
    p = geometry.poses(sc, times, g)
    mine = np.stack(
        [
            *geometry.object_clearances(points, p, g),
            geometry.terrain_clearance(
                points, heights, native.flatness_maps(env, heights), np.arange(n), g
            ),
            geometry.body_clearance(points, g),
        ],
        -1,
    )
    theirs = jax.jit(jax.vmap(lambda qq, s, h: env.clearances(qq, s, h, 3.0)))(
        jnp.asarray(q), scenarios, jnp.asarray(heights)
    )
    np.testing.assert_allclose(mine, np.asarray(theirs), atol=1e-4)
    assert (mine < 0).any() and (mine > 0).any()


@pytest.mark.slow
def test_bench_quick_writes_the_contract(tmp_path, capsys):
    out = str(tmp_path / "B.json")
    assert main(["bench", "--quick", "--out", out]) == 0
    record = json.loads(open(out).read())
    assert list(record) == list(CONTRACT)
    for name, keys in CONTRACT.items():
        if keys is not None:
            assert set(record[name]) == keys
            for key, value in record[name].items():
                if key == "pair_ratios":
                    # Each side's runs dominate the other's by these factors, so the ratio of
                    # the medians lies between the extremes.
                    assert len(value) == 3 and min(value) > 0, (name, value)
                    assert min(value) - 2e-3 <= record[name]["ratio"] <= max(value) + 2e-3
                    continue
                assert isinstance(value, float) and math.isfinite(value), (name, key)
                assert 0.0 <= value <= 1.0 if key.endswith("success") else value > 0, (name, key)
    e = record["eval_irl"]
    assert e["ratio"] == pytest.approx(e["native_s"] / e["jax_s"])
    assert abs(e["jax_success"] - e["native_success"]) <= 1 / 8  # the same agent on 8 episodes
    scaling = record["scaling"]
    assert scaling["episodes"]["n"] == [8, 16] and len(scaling["episodes"]["native_s"]) == 2
    assert scaling["horizon"]["h"] == [8] and len(scaling["horizon"]["jax_s"]) == 1
    # One measurement of the 8 episodes at horizon 8 serves all three.
    for curve in ("episodes", "horizon"):
        assert scaling[curve]["jax_s"][0] == e["jax_s"]
        assert scaling[curve]["pair_ratios"][0] == e["pair_ratios"]
    for name in ("nuts", "nuts_fit"):
        n = record[name]
        assert n["ratio"] == pytest.approx(n["blackjax_ess_per_s"] / n["numpyro_ess_per_s"])
        assert n["blackjax_rhat_max"] >= 1.0 - 1e-3 and n["numpyro_rhat_max"] >= 1.0 - 1e-3
    machine = record["machine"]
    assert machine["cores"] >= 1 and machine["packages"]["numpyro"]
    assert machine["settings"]["numpyro"]["dense_mass"] is True
    assert len(machine["load_average_start"]) == len(machine["load_average_end"]) == 3
    png = tmp_path / "B_scaling.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "wrote" in capsys.readouterr().out


def test_measure_warms_each_program_and_horizon_once_and_measures_each_point_once(monkeypatch):
    """The JAX side runs untimed once per new chunk program, on at most ``WARMUP_EPISODES``
    episodes in that program's queue; the native side once per new horizon on those episodes; a
    point asked for again is not measured again."""
    calls = []

    class FakeRunner:
        def __init__(self, n, horizon, queue):
            # Sets of up to 64 episodes share one program, larger ones another.
            self.n, self.horizon, self.slots = n, horizon, 8
            self.size = queue or (64 if n <= 64 else 128)

        def __call__(self, start):
            calls.append(("warm", self.n, self.horizon, self.size))

    def fake_pair(env, config, horizon):
        def run_jax(scenarios):
            calls.append(("jax", len(scenarios), horizon))
            return 0.5

        def prepare_native(scenarios):
            return lambda: calls.append(("native", len(scenarios), horizon)) or 0.5

        def runner(scenarios, queue=None):
            return FakeRunner(len(scenarios), horizon, queue)

        return eval_irl.EvalPair(run_jax, prepare_native, runner)

    monkeypatch.setattr(eval_irl, "_make_eval_pair", fake_pair)
    monkeypatch.setattr(eval_irl, "sample_scenarios", lambda n, seed: range(n))
    measure = eval_irl.make_measure(None, config.BenchConfig(repeats=2))
    for n, h in ((8, 8), (16, 8), (8, 8), (100, 8), (8, 4), (100, 4)):
        measure(n, h)
    timed = {(n, h): [("jax", n, h), ("native", n, h)] * 2 for n in (8, 16, 100) for h in (4, 8)}
    k = eval_irl.WARMUP_EPISODES
    assert k < 100
    assert calls == [
        ("warm", 8, 8, 64),
        ("native", 8, 8),
        *timed[8, 8],
        *timed[16, 8],  # same program, same horizon: no warm-up
        ("warm", k, 8, 128),  # a new program: k episodes in its own queue, not the whole set
        *timed[100, 8],
        ("warm", 8, 4, 64),
        ("native", 8, 4),  # a new horizon: the native side's first call
        *timed[8, 4],
        ("warm", k, 4, 128),
        *timed[100, 4],
    ]
    calls.clear()
    eval_irl.make_measure(None, config.BenchConfig(repeats=1))(100, 2)
    assert calls[:2] == [("warm", k, 2, 128), ("native", k, 2)]  # not the whole set


@pytest.mark.slow
def test_bench_only_runs_the_comparisons_named(tmp_path, capsys, monkeypatch):
    """``--only env`` runs that comparison alone, and needs no NumPyro."""
    monkeypatch.setitem(sys.modules, "numpyro", None)  # ``import numpyro`` now fails
    out = str(tmp_path / "B.json")
    assert main(["bench", "--quick", "--only", "env", "--out", out]) == 0
    record = json.loads(open(out).read())
    assert list(record) == ["env", "machine"]
    assert record["machine"]["settings"]["only"] == ["env"]
    assert not (tmp_path / "B_scaling.png").exists()
    assert "env" in capsys.readouterr().out


def test_bench_bad_output_path_is_one_line(tmp_path, capsys):
    out = str(tmp_path / "missing" / "B.json")
    assert main(["bench", "--quick", "--out", out]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and err.count("\n") == 1 and "missing" in err
    assert not os.path.exists(out)


def test_bench_nuts_without_numpyro_is_one_line(tmp_path, capsys, monkeypatch):
    """NumPyro is optional: asking for ``nuts`` without it says so in one line, runs nothing and
    writes nothing."""
    monkeypatch.setitem(sys.modules, "numpyro", None)  # ``import numpyro`` now fails
    out = tmp_path / "B.json"
    assert main(["bench", "--quick", "--only", "env,nuts", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and err.count("\n") == 1
    assert "NumPyro" in err and "excavator_jax[bench]" in err
    assert not out.exists()


def test_heightfields_in_blocks_are_each_scenarios_terrain(env, scenarios, monkeypatch):
    """Generated in padded blocks (one compiled generator for every set size), each terrain is
    its scenario's own."""
    from excavator_jax.sim import terrain

    monkeypatch.setattr(native, "HEIGHTFIELD_BLOCK", 3)
    subset = scenarios[:5]
    heights = native.heightfields(env, subset)
    assert heights.shape[0] == 5
    for i in range(5):
        expected = terrain.generate_heightfield(int(subset.terrain_seed[i]), env.config.terrain)
        np.testing.assert_allclose(heights[i], np.asarray(expected), rtol=0, atol=1e-6)


def test_the_numpyro_side_counts_its_gradients_without_changing_its_draws():
    """``statistics=True`` returns every iteration's leapfrog steps (warm-up first) and the kept
    draws' acceptance and divergences beside the same draws."""
    from excavator_jax.studies.bench.nuts import make_numpyro_nuts

    def logdensity(p):
        return -0.5 * jnp.sum((p["x"] / jnp.array([1.0, 3.0])) ** 2)

    keys = jax.random.split(jax.random.key(0), 2)
    starts = {"x": jnp.array([[1.0, -2.0], [0.5, 4.0]])}
    plain = make_numpyro_nuts(logdensity, 30, 40)(keys, starts)
    draws, stats = make_numpyro_nuts(logdensity, 30, 40, 0.7, statistics=True)(keys, starts)
    assert plain["x"].shape == draws["x"].shape == (2, 40, 2)
    assert stats["num_steps"].shape == (2, 70) and int(stats["num_steps"].min()) >= 1
    assert stats["accept_prob"].shape == stats["diverging"].shape == (2, 40)
    assert 0.0 <= float(stats["accept_prob"].min()) <= float(stats["accept_prob"].max()) <= 1.0
    same_target = make_numpyro_nuts(logdensity, 30, 40, statistics=True)(keys, starts)[0]
    np.testing.assert_allclose(np.asarray(same_target["x"]), np.asarray(plain["x"]), rtol=1e-6)
    assert not np.allclose(np.asarray(draws["x"]), np.asarray(plain["x"]))  # the target counts


def test_the_nuts_sides_take_turns_one_pair_per_seed():
    from excavator_jax.studies.bench.nuts import alternate

    calls = []
    sides = {name: (lambda seed, name=name: calls.append((name, seed)) or seed) for name in "ab"}
    assert alternate(sides, 3, 10) == {"a": [10, 11, 12], "b": [10, 11, 12]}
    assert calls == [("a", 10), ("b", 10), ("a", 11), ("b", 11), ("a", 12), ("b", 12)]


def test_the_env_comparison_steps_a_random_allowed_action(env, scenarios, reset_fn, step_fn):
    from excavator_jax.studies.bench.env_steps import make_random_step, prepare_batched

    states = reset_fn(scenarios)
    keys = jax.random.split(jax.random.key(0), len(scenarios))
    stepped = jax.jit(jax.vmap(make_random_step(env)))(states, keys)
    logits = jnp.where(states.allowed, 0.0, -jnp.inf)
    actions = jax.vmap(jax.random.categorical)(keys, logits)
    chosen = np.take_along_axis(np.asarray(states.allowed), np.asarray(actions)[:, None], 1)
    assert chosen.all()
    expected = step_fn(states, actions)
    np.testing.assert_allclose(stepped.qpos, expected.qpos, atol=1e-6)
    np.testing.assert_array_equal(stepped.t, expected.t)
    run, compile_s = prepare_batched(make_random_step(env), states, len(scenarios))
    assert compile_s > 0 and run() > 0 and run() > 0  # each call times one decision of the batch


def test_the_scaling_curves_take_their_points_in_order_and_plot_both(tmp_path):
    import dataclasses

    from excavator_jax.studies.bench.config import EVAL_HORIZON
    from excavator_jax.studies.bench.scaling import plot_scaling, scaling_curves, scaling_png

    small = dataclasses.replace(
        config.BenchConfig(),
        scaling_episodes=(10, 30),
        scaling_horizons=(2, 4),
        horizon_episodes=10,
        repeats=2,
    )
    calls = []

    def measure(n, h):
        calls.append((n, h))
        return {"jax_s": n * h / 100, "native_s": n * h / 10, "pair_ratios": [10.0, 10.0]}

    curves = scaling_curves(measure, small, progress=lambda _: None)
    assert calls == [(10, EVAL_HORIZON), (30, EVAL_HORIZON), (10, 2), (10, 4)]
    assert curves["episodes"]["n"] == [10, 30] and curves["episodes"]["repeats"] == [2, 2]
    assert curves["episodes"]["native_s"] == [10 * EVAL_HORIZON / 10, 30 * EVAL_HORIZON / 10]
    assert curves["horizon"]["h"] == [2, 4] and curves["horizon"]["episodes"] == 10
    png = scaling_png(str(tmp_path / "B.json"))
    assert png == str(tmp_path / "B_scaling.png")
    plot_scaling(curves, png)
    with open(png, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
