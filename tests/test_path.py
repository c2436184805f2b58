"""The path distance: free space as the environment sees it, the field as Dijkstra finds it, no
pocket on the grid, a greedy descent that arrives; the module, the features and the agent that
read it."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

import excavator_jax as ex
from excavator_jax.agents import modular
from excavator_jax.agents.policy import carry_context, vmap_act, vmap_init
from excavator_jax.irl import free_space, path
from excavator_jax.irl.features import LookaheadConfig, features_of_demos
from excavator_jax.irl.likelihood import design_tensor
from excavator_jax.irl.modules import Module, available_modules, default_modules, modules_by_name
from excavator_jax.sim import collision, terrain
from excavator_jax.sim.env import NUM_ACTIONS, hold_action
from excavator_jax.sim.scene import arm_points

CONFIG = path.PathConfig()


#: The bare field's agent: all the weight on ``path_placement``; greedy, it takes the allowed
#: action of the smallest path distance (``gamma ** d`` falls with ``d``).
BARE = {"r": [1.0], "gamma": [0.99], "eta": 1.0}


@pytest.fixture(scope="module")
def layouts(env):
    """Three LHS layouts where the rock lengthens the paths of 2,000 or more nodes (it often
    does not: the shortest way lifts the bucket over it), and the first again without its rock
    (moved to a corner of the worksite); their terrains."""
    scenarios = ex.sample_scenarios(40, seed=7)[np.array([23, 34, 35, 23])]
    rock_xy = np.asarray(scenarios.rock_xy).copy()
    rock_xy[-1] = (-13.0, -13.0)
    scenarios = scenarios.replace(rock_xy=rock_xy)
    return scenarios, jax.vmap(env.terrain_heights)(scenarios)


@pytest.fixture(scope="module")
def masks(env, layouts):
    """``(free, goal)``, ``(4, S, B, K)`` bool each."""
    free_space_of = lambda x: free_space.free_space(env, x[0], x[1], CONFIG)
    return jax.jit(lambda s, h: jax.lax.map(free_space_of, (s, h)))(*layouts)


@pytest.fixture(scope="module")
def bare():
    """The bare field's agent, the policy."""
    from excavator_jax.sim.env import default_env

    return modular.irl_policy(default_env(), BARE, modules_by_name("path_placement"), greedy=True)


@pytest.fixture(scope="module")
def started(layouts, reset_fn, bare):
    """The layouts' start states, keys and the bare agent's carries (θ, field) from its init."""
    scenarios, _ = layouts
    states = reset_fn(scenarios)
    keys = jax.random.split(jax.random.key(0), len(scenarios))
    contexts = jax.tree.map(lambda x: jnp.repeat(x, len(scenarios), 0), bare.contexts)
    init = jax.jit(lambda s, k, c: vmap_init(bare.init_fn)(None, s, k, c))
    return states, keys, init(states, keys, contexts)


@pytest.fixture(scope="module")
def fields(started):
    """``(4, S, B, K)`` uint8, the layouts' fields (through the agent's init)."""
    return np.asarray(started[2][1])


@pytest.fixture(scope="module")
def read(env):
    return jax.jit(lambda field, q: path.path_distance(env, field, q, CONFIG))


def _nodes(env):
    lower, spacing, shape = free_space.grid_axes(env, CONFIG)
    index = np.stack(np.meshgrid(*map(np.arange, shape), indexing="ij"), -1)
    return (lower + spacing * index).astype(np.float32)  # (S, B, K, 3)


def _dijkstra(free: np.ndarray, goal: np.ndarray, weight: float) -> np.ndarray:
    """SciPy's Dijkstra over the free nodes, 6-connected, from the goal nodes; inf unreached."""
    index = np.arange(free.size).reshape(free.shape)
    rows, cols = [], []
    for axis in range(3):
        a = np.delete(index, -1, axis).ravel()
        b = np.delete(index, 0, axis).ravel()
        both = free.ravel()[a] & free.ravel()[b]
        rows += [a[both], b[both]]
        cols += [b[both], a[both]]
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    graph = csr_matrix((np.full(rows.size, weight), (rows, cols)), shape=(free.size,) * 2)
    sources = np.nonzero(goal.ravel())[0]
    return dijkstra(graph, indices=sources, min_only=True).reshape(free.shape)


def _decisions(field: np.ndarray) -> np.ndarray:
    return np.where(field == path.UNREACHED, np.inf, field * CONFIG.cell_decisions)


@pytest.fixture(scope="module")
def reference(env):
    """The environment's own clearances at every node (rock, truck, terrain, body) and whether
    the bucket is in the dump area there."""
    kept = jnp.asarray([collision.COLLIDERS.index(c) for c in ("rock", "truck", "terrain", "body")])

    @jax.jit
    def clearances(s, h):
        nodes = jnp.asarray(_nodes(env))
        bucket = arm_points(nodes, env.arm)[..., 3, :]
        in_dump = collision.dump_sdf(bucket, env.poses(s, 0.0), env.objects) < 0.0
        return env.clearances(nodes, s, h, 0.0)[..., kept], in_dump

    return lambda s, h: tuple(map(np.asarray, clearances(s, h)))


def _assert_free_space_is(reference, free, goal):
    clear, in_dump = reference
    expected = np.all(clear > CONFIG.margin, -1)
    # Float rounding may only decide nodes within a hair of the margin.
    differ = expected != np.asarray(free)
    assert np.all(np.min(np.abs(clear - CONFIG.margin), -1)[differ] < 1e-4)
    assert differ.sum() <= 2 and 0.2 < expected.mean() < 0.8
    assert np.array_equal(in_dump & np.asarray(free), np.asarray(goal))
    return expected


def test_free_space_is_the_environments_clearance_at_every_node(layouts, masks, reference):
    scenarios, heights = layouts
    for e in range(3):
        _assert_free_space_is(reference(scenarios[e], heights[e]), masks[0][e], masks[1][e])
        assert np.asarray(masks[1][e]).any()


def test_free_space_on_a_steep_terrain_checks_every_sphere(env, layouts, reference):
    # A wall a metre and a half high within one cell, under the arm's reach: steeper than
    # STEEPEST_COSINE, so the terrain check may not skip the spheres standing high above it.
    scenarios, heights = layouts
    x, y = map(np.asarray, terrain.grid_xy(env.config.terrain))
    wall = np.where((x > 4.0) & (x < 9.0) & (np.abs(y) < 6.0), 0.9, -0.6).astype(np.float32)
    steep = np.maximum(np.asarray(heights[0]), wall)
    flatness = np.asarray(terrain.flatness(jnp.asarray(steep), env.config.terrain))
    assert flatness.min() < free_space.STEEPEST_COSINE * terrain.FLATNESS_STEPS
    one = jax.jit(lambda s, h: free_space.free_space(env, s, h, CONFIG))
    free, goal = one(scenarios[0], jnp.asarray(steep))
    expected = _assert_free_space_is(reference(scenarios[0], steep), free, goal)
    flat = _assert_free_space_is(
        reference(scenarios[0], heights[0]), *one(scenarios[0], heights[0])
    )
    assert (flat & ~expected).sum() > 100  # the wall blocks nodes that the terrain left free


def test_free_space_on_a_slope_between_the_levels_checks_the_steeper_levels_spheres(
    env, layouts, reference
):
    # A ramp rising 1.2 m per metre (50°, cosine 0.64) under the arm's reach: steeper than the
    # first level of TERRAIN_COSINES (0.7), so the check takes the next level's table, whose
    # spheres stand higher above the ground.
    scenarios, heights = layouts
    x, y = map(np.asarray, terrain.grid_xy(env.config.terrain))
    ramp = np.clip(np.minimum(1.2 * (x - 4.0), 1.2 * (6.0 - np.abs(y))) - 0.6, -0.6, 0.9)
    sloped = np.maximum(np.asarray(heights[0]), ramp.astype(np.float32))
    flatness = np.asarray(terrain.flatness(jnp.asarray(sloped), env.config.terrain))
    steepest = flatness.min() / terrain.FLATNESS_STEPS
    assert free_space.TERRAIN_COSINES[1] <= steepest < free_space.TERRAIN_COSINES[0]
    one = jax.jit(lambda s, h: free_space.free_space(env, s, h, CONFIG))
    expected = _assert_free_space_is(
        reference(scenarios[0], sloped), *one(scenarios[0], jnp.asarray(sloped))
    )
    flat = _assert_free_space_is(
        reference(scenarios[0], heights[0]), *one(scenarios[0], heights[0])
    )
    assert (flat & ~expected).sum() > 100  # the ramp blocks nodes that the terrain left free


def test_the_generated_terrains_are_gentler_than_the_terrain_checks_bound(env):
    heights = jax.vmap(lambda k: terrain.generate_heightfield(k, env.config.terrain))(
        jnp.arange(200)
    )
    flatness = jax.vmap(lambda h: terrain.flatness(h, env.config.terrain))(heights)
    # Their steepest cells are crater walls of about 54° (cosine 0.59); a steeper terrain is
    # still right, only slower (every covering sphere checked).
    steepest = float(np.min(np.asarray(flatness))) / terrain.FLATNESS_STEPS
    assert steepest > free_space.STEEPEST_COSINE + 0.05


def test_the_agents_init_computes_the_fields(env, layouts, fields):
    # ``path_field`` one scenario at a time is what the agent's init computes over a batch.
    one = jax.jit(lambda s, h: path.path_field(env, s, h, CONFIG))
    np.testing.assert_array_equal(one(layouts[0][1], layouts[1][1]), fields[1])


def test_the_field_is_scipys_dijkstra(masks, fields):
    for e in range(fields.shape[0]):
        free, goal = np.asarray(masks[0][e]), np.asarray(masks[1][e])
        expected = _dijkstra(free, goal, CONFIG.cell_decisions)
        np.testing.assert_array_equal(_decisions(fields[e]), expected)
        assert np.isfinite(expected).sum() > 0.5 * free.sum()  # most free space reaches it


def test_the_search_is_dijkstra_on_small_random_grids():
    rng = np.random.default_rng(3)
    shape = (9, 7, 6)
    for density in (0.55, 0.7, 0.9):
        free = rng.random(shape) < density
        goal = free & (rng.random(shape) < 0.02)
        goal[0, 0, 0] = free[0, 0, 0] = True
        # The search packs poses stick-major (free_space.PathGrid's order).
        packed = [
            path._pack(jnp.asarray(np.swapaxes(m, 1, 2).reshape(9, -1)), shape)
            for m in (free, goal)
        ]
        field = np.asarray(path._decode(path._search(*packed, shape[1]), shape))
        np.testing.assert_array_equal(_decisions(field), _dijkstra(free, goal, 2.0))


def test_every_reachable_node_has_a_closer_neighbour(fields):
    # No pocket: from every node that reaches the dump area, one action's neighbour is a cell
    # closer (the field is a breadth-first distance: exactly one).
    for field in fields.astype(int):
        padded = np.pad(field, 1, constant_values=path.UNREACHED)
        around = [
            np.roll(padded, shift, axis)[1:-1, 1:-1, 1:-1] for axis in range(3) for shift in (1, -1)
        ]
        best = np.min(around, axis=0)
        away = (field != path.UNREACHED) & (field > 0)
        assert away.sum() > 1000
        np.testing.assert_array_equal(best[away], field[away] - 1)


def test_a_greedy_descent_arrives_with_the_rock_in_the_way(env, layouts, fields, read):
    scenario = layouts[0][0]
    # Without its rock (the last layout), many nodes of the first are nearer the dump area.
    longer = (fields[0] != path.UNREACHED) & (fields[0] > fields[3])
    assert longer.sum() > 1500
    lower, spacing, _ = free_space.grid_axes(env, CONFIG)
    poses = env.poses(scenario, 0.0)

    @jax.jit
    def step(q):
        bucket = arm_points(q, env.arm)[3]
        return hold_action(env, q, jnp.arange(NUM_ACTIONS), 1)[0], collision.dump_sdf(
            bucket, poses, env.objects
        )

    rng = np.random.default_rng(0)
    starts = np.argwhere(longer)[rng.choice(longer.sum(), 8, replace=False)]
    for start in starts:
        q = jnp.asarray(lower + spacing * start, jnp.float32)
        value = float(read(fields[0], q))
        for _ in range(env.config.max_decisions):
            nxt, gap = step(q)
            if float(gap) < 0:
                break
            values = np.asarray(read(fields[0], nxt))
            assert values.min() < value, f"stalled at {np.asarray(q)} ({value} decisions)"
            q, value = nxt[int(np.argmin(values))], float(values.min())
        else:
            pytest.fail(f"no arrival from node {start}")


def test_off_field_poses_read_a_finite_documented_value(env, fields, read):
    lower, spacing, shape = free_space.grid_axes(env, CONFIG)
    blocked = np.argwhere(fields[0] == path.UNREACHED)[:50]
    values = np.asarray(read(fields[0], jnp.asarray(lower + spacing * blocked, jnp.float32)))
    np.testing.assert_array_equal(values, CONFIG.unreachable)
    assert path.off_field(values, CONFIG).all()
    q = np.random.default_rng(1).uniform(env.arm.joint_lower, env.arm.joint_upper, (500, 3))
    values = np.asarray(read(fields[0], jnp.asarray(q, jnp.float32)))
    assert np.all(np.isfinite(values)) and values.min() >= 0.0
    assert values.max() <= CONFIG.unreachable


def test_a_pose_beside_an_obstacle_reads_its_free_neighbours_time(env, fields, read):
    # Halfway from a node that reaches the dump area to a neighbour that does not (an obstacle's
    # node, within the margin), the pose reads the mean of the free node's time and the blocked
    # node's count: BLOCKED_STEP cells beyond the nearest of the 8 nodes around the pose, not
    # ``unreachable``, which would raise a wall where demonstrators walk.
    lower, spacing, shape = free_space.grid_axes(env, CONFIG)
    field = fields[0].astype(int)
    reached = field != path.UNREACHED
    found = 0
    for axis in range(3):
        a = [slice(None)] * 3
        b = [slice(None)] * 3
        a[axis], b[axis] = slice(0, -1), slice(1, None)
        pairs = np.argwhere(reached[tuple(a)] & ~reached[tuple(b)])
        # Inside the grid along the other axes, so that the 8 nodes around are node + {0, 1}^3.
        pairs = pairs[np.all(pairs < np.asarray(shape) - 1, axis=1)][:20]
        for node in pairs:
            step = np.eye(3, dtype=int)[axis]
            q = lower + spacing * (node + 0.5 * step)
            value = float(read(fields[0], jnp.asarray(q, jnp.float32)))
            own = field[tuple(node)] * CONFIG.cell_decisions
            assert value <= own + 0.5 * path.BLOCKED_STEP * CONFIG.cell_decisions + 1e-4
            assert value < CONFIG.unreachable / 2
            # A thousandth of a cell off the node along the other axes, the nodes around the
            # pose are node + {0, 1}^3 whatever the rounding of its grid coordinates: the value
            # is the mean of the free node's time and the blocked node's count.
            q = lower + spacing * (node + 0.5 * step + 1e-3 * (1 - step))
            value = float(read(fields[0], jnp.asarray(q, jnp.float32)))
            corners = [field[tuple(node + np.asarray(c))] for c in np.ndindex(2, 2, 2)]
            blocked = (min(corners) + path.BLOCKED_STEP) * CONFIG.cell_decisions
            assert value == pytest.approx(0.5 * own + 0.5 * blocked, abs=0.05)
            found += 1
    assert found >= 40


def test_the_path_distance_is_the_dump_areas_only():
    with pytest.raises(ex.InputError, match="path distance is defined for"):
        Module("rock_path", ("rock",), 1.0, "path")
    module = available_modules()["path_placement"]
    assert module == Module("path_placement", ("dump",), 1.0, "path")
    assert modules_by_name("obstacle_avoidance,path_placement")[1] == module


def test_features_of_demos_compute_the_path_only_when_asked(env, still_demos):
    lookahead = LookaheadConfig()
    plain = features_of_demos(still_demos, env, lookahead)
    with_path = features_of_demos(still_demos, env, lookahead, CONFIG)
    assert plain.path is None
    for name in ("spatial", "temporal", "allowed", "actions", "valid"):
        np.testing.assert_array_equal(getattr(plain, name), getattr(with_path, name))
    valid = np.asarray(with_path.valid)
    assert with_path.path.shape == valid.shape + (NUM_ACTIONS,)
    assert np.all(np.isfinite(with_path.path)) and not np.any(with_path.path[~valid])
    # The arm holds still: every timestep of an episode reads the same distances.
    np.testing.assert_array_equal(with_path.path[0, 0], with_path.path[0, 4])
    modules = (*default_modules(), available_modules()["path_placement"])
    assert design_tensor(with_path, modules).dist.shape[0] == 4
    with pytest.raises(ex.InputError, match="path distance"):
        design_tensor(plain, modules)


def test_the_path_agent_takes_the_allowed_action_nearest_along_the_path(env, started, bare):
    states, keys, carries = started
    batched = jax.jit(lambda c, s, k: vmap_act(bare.act_fn, bare.act_block)(None, c, s, k))
    one_by_one = jax.jit(jax.vmap(bare.act_fn, in_axes=(None, 0, 0, 0)))
    actions, kept = batched(carries, states, keys)
    np.testing.assert_array_equal(kept[1], carries[1])  # the fields are handed back
    np.testing.assert_array_equal(actions, one_by_one(None, carries, states, keys)[0])
    distances = jax.vmap(lambda f, q: path.action_path_distances(env, f, q, CONFIG))(
        carries[1], states.data.qpos
    )
    best = np.argmin(np.where(np.asarray(states.allowed), np.asarray(distances), np.inf), -1)
    np.testing.assert_array_equal(actions, best)


def test_agents_without_the_path_module_are_as_before(env):
    theta = {"r": np.array([0.4, 0.6]), "gamma": np.array([0.6, 0.8]), "eta": 0.1}
    policy = modular.irl_policy(env, theta)
    assert policy.init_fn is carry_context
    assert policy.act_fn == modular.IRLAct(env, default_modules(), LookaheadConfig())
