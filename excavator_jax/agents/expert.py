"""The expert demonstrator: a receding-horizon sampling planner on the environment's own model.

It stands in for the paper's human operator. At every decision it scores 82 candidate action
sequences (by default) over ``horizon`` decisions and takes the first action of a good one:

* candidates: structured ones ("hold action a for k decisions, then b"), the previous best plan
  shifted by one decision (the warm start, kept in the policy's carry), random segment mutations
  of it, and random three-segment plans;
* rollouts are cheap: joint angles are integrated as ``qpos + ACTION_DIRECTIONS[a] * speed * dt``
  clipped to the joint ranges (the servos track within a few hundredths of a second), and the arm
  is placed by the closed-form kinematics (``scene.arm_points``); clearances come from
  ``env.clearances`` with the rover on its predicted straight path (``env.poses``). No MJX
  physics runs inside the planner;
* cost: the bucket's signed distance to the dump area (its minimum over the plan, its mean and
  its final value), a bonus for arriving (larger when earlier), a quadratic penalty on clearance
  from the rock and the rover below the style's safety margin, a heavy penalty on any predicted
  collision (rock, rover, truck, terrain or the machine's own body), and a small cost per change
  of action;
* the choice: the best cost of each allowed first action, then a Boltzmann draw over those
  (``ExpertStyle.temperature``): human-like variability, not the argmax every time.

This is deliberately not the modular-IRL family (a softmax of discounted "psychological
distances"): it optimises a cost over explicit model rollouts and knows the arm's body, which
the IRL model has no notion of.

Per-demonstrator styles (``ExpertStyle``) vary the safety margin, a preferred side of the rock
and the aggressiveness; ``expert_styles(k, seed)`` draws k distinct ones. Everything is pure and
deterministic given the keys passed in.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from excavator_jax.agents.demonstrator import Demonstrator, styled_policy
from excavator_jax.agents.policy import Policy
from excavator_jax.core.errors import InputError
from excavator_jax.sim import collision
from excavator_jax.sim.env import NOOP, NUM_ACTIONS, Env, State, hold_action
from excavator_jax.sim.scene import arm_points

#: Episodes whose plans are costed together (``Policy.act_block``). One episode's 1,632 checked
#: poses give intermediates of some hundred kB per collider (the terrain check's 34 covering
#: spheres a pose): 8 episodes at a time keep them in the CPU's caches
#: (``experiments/profile_expert.py`` measures it), and blocks of finished episodes are skipped
#: while a pool fills and empties.
ACT_BLOCK = 8


@struct.dataclass
class ExpertStyle:
    """One demonstrator's habits (a frozen pytree: styles can be passed traced, or vmapped).

    Attributes:
      safety_margin: metres of clearance from the rock and the rover below which the plan is
        penalised.
      detour_side: preferred side of the rock while passing it: +1 radially outside (beyond the
        rock, seen from the machine), -1 inside (between the machine and the rock), 0 none.
      aggressiveness: multiplies the progress weight (hurry) and divides the temperature.
      temperature: Boltzmann temperature of the final choice among first actions, in cost units
        (about metres of distance to the dump area).
    """

    safety_margin: float = 0.5
    detour_side: float = 0.0
    aggressiveness: float = 1.0
    temperature: float = 0.05


@dataclasses.dataclass(frozen=True)
class ExpertConfig:
    """Static settings of the planner (sizes, weights; metres and decisions).

    The default sizes (82 plans of 12 decisions) were chosen by measurement: they succeeded on all
    40 training and 100 LHS scenarios (median 41 and 36.5 decisions), as 196 plans of 16 decisions
    did on the 40 and 200 LHS scenarios, with a third of their plan steps per decision.

    Attributes:
      horizon: decisions per candidate plan.
      switch_steps: switch points k of the structured "a for k, then b" candidates.
      num_mutations: random segment mutations of the warm-started plan.
      num_random: random three-segment plans.
      min_weight, mean_weight, final_weight: weights of the minimum, mean and final positive
        part of the bucket's signed distance to the dump area along the plan, per metre.
      arrival_bonus: cost removed when the plan's bucket enters the dump area.
      early_bonus: further cost removed per decision of the horizon left at arrival.
      clearance_weight: per square metre of rock/rover clearance below the safety margin, per
        decision.
      contact_margin: metres of truck, terrain and machine-body clearance below which the plan is
        penalised as for the rock and the rover (covers servo lag and the model's own tolerance).
      collision_cost: cost of a plan that penetrates any collider before it arrives.
      change_cost: cost per change of action along the plan (from the last action taken).
      side_weight: per metre of radial offset on the non-preferred side while near the rock.
      side_range: metres of horizontal distance from the rock's surface within which the side
        preference applies.
    """

    horizon: int = 12
    switch_steps: tuple[int, ...] = (4,)
    num_mutations: int = 16
    num_random: int = 16
    min_weight: float = 1.0
    mean_weight: float = 1.0
    final_weight: float = 1.0
    arrival_bonus: float = 10.0
    early_bonus: float = 0.5
    clearance_weight: float = 10.0
    contact_margin: float = 0.15
    collision_cost: float = 1000.0
    change_cost: float = 0.02
    side_weight: float = 0.3
    side_range: float = 2.0

    @property
    def num_candidates(self) -> int:
        structured = NUM_ACTIONS * NUM_ACTIONS * len(self.switch_steps)
        return structured + 1 + self.num_mutations + self.num_random


class ExpertCarry(NamedTuple):
    """The planner's memory over one episode.

    Attributes:
      plan: ``(horizon,)`` int32, the plan chosen at the last decision (its first action taken).
      last_action: int32, the action taken at the last decision (``NOOP`` at the start).
    """

    plan: jax.Array
    last_action: jax.Array


def expert_styles(k: int, seed: int) -> list[ExpertStyle]:
    """``k`` distinct demonstrator styles, the same for the same ``seed``.

    Margins are drawn in [0.3, 0.9] m, aggressiveness in [0.7, 1.4], temperature in
    [0.02, 0.08], and detour sides cycle through -1, 0, +1 from a random start.
    """
    if int(k) != k or k < 1:
        raise InputError(f"k: expected a positive integer number of styles, got {k!r}")
    rng = np.random.default_rng(seed)
    margins = rng.uniform(0.3, 0.9, k)
    aggressiveness = rng.uniform(0.7, 1.4, k)
    temperature = rng.uniform(0.02, 0.08, k)
    sides = (np.arange(k) + rng.integers(3)) % 3 - 1
    return [
        ExpertStyle(
            safety_margin=float(margins[i]),
            detour_side=float(sides[i]),
            aggressiveness=float(aggressiveness[i]),
            temperature=float(temperature[i]),
        )
        for i in range(int(k))
    ]


def _structured_plans(config: ExpertConfig) -> np.ndarray:
    """``(A * A * len(switch_steps), horizon)`` int32 plans: a for k decisions, then b."""
    h = np.arange(config.horizon)
    rows = [
        np.where(h < k, a, b)
        for a in range(NUM_ACTIONS)
        for b in range(NUM_ACTIONS)
        for k in config.switch_steps
    ]
    return np.stack(rows).astype(np.int32)


def candidate_plans(carry: ExpertCarry, key: jax.Array, config: ExpertConfig) -> jax.Array:
    """All candidate plans of one decision, ``(num_candidates, horizon)`` int32.

    Row order: the structured plans, the shifted warm start, its mutations, random plans.
    """
    horizon = config.horizon
    h = jnp.arange(horizon)
    warm = jnp.concatenate([carry.plan[1:], carry.plan[-1:]])
    k_mut, k_rand = jax.random.split(key)

    def mutate(k):
        k1, k2, k3 = jax.random.split(k, 3)
        start = jax.random.randint(k1, (), 0, horizon)
        length = jax.random.randint(k2, (), 1, horizon + 1)
        action = jax.random.randint(k3, (), 0, NUM_ACTIONS)
        return jnp.where((h >= start) & (h < start + length), action, warm)

    def three_segments(k):
        k1, k2 = jax.random.split(k)
        actions = jax.random.randint(k1, (3,), 0, NUM_ACTIONS)
        cuts = jnp.sort(jax.random.randint(k2, (2,), 0, horizon + 1))
        return jnp.where(h < cuts[0], actions[0], jnp.where(h < cuts[1], actions[1], actions[2]))

    mutations = jax.vmap(mutate)(jax.random.split(k_mut, config.num_mutations))
    randoms = jax.vmap(three_segments)(jax.random.split(k_rand, config.num_random))
    return jnp.concatenate(
        [jnp.asarray(_structured_plans(config)), warm[None], mutations, randoms], axis=0
    ).astype(jnp.int32)


def _shared_poses(config: ExpertConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Which checked poses of one decision's plans are distinct, by the plans' row order.

    Pose ``j`` of a plan (``2H`` per plan: each decision's midpoint, then its end) depends only
    on the plan's first ``j // 2 + 1`` actions. The structured plans "a for k decisions, then b"
    share their first ``2k`` poses for every ``b``, so of their poses only the distinct ones
    are checked (the other candidates are drawn at run time: all their poses are checked).

    Returns:
      ``(plan, pose, source)``: the distinct poses as plan rows ``(U,)`` and pose indices
      ``(U,)``, and ``source`` ``(num_candidates, 2H)``, the index into them of every pose.
    """
    structured = _structured_plans(config)
    poses = 2 * config.horizon
    seen: dict[tuple[int, ...], int] = {}
    plan, pose, source = [], [], np.zeros((config.num_candidates, poses), np.int32)
    for i in range(config.num_candidates):
        for j in range(poses):
            key = (j % 2, *structured[i, : j // 2 + 1]) if i < len(structured) else (i, j)
            if key not in seen:
                seen[key] = len(plan)
                plan.append(i)
                pose.append(j)
            source[i, j] = seen[key]
    return np.asarray(plan, np.int32), np.asarray(pose, np.int32), source


def _plan_cost(
    config: ExpertConfig,
    style: ExpertStyle,
    plan,
    last_action,
    clear,
    bucket,
    dump,
    rock,
    rock_radius,
):
    """The cost of one plan from what its rollout met (``plan_cost_fn``'s terms): progress to
    the dump zone (less the arrival bonus), clearance shortfalls, a collision, the wrong side of
    the rock, and action changes.

    Args:
      plan: ``(H,)`` int32 actions; ``last_action`` the one taken before it.
      clear: ``(2H, len(COLLIDERS))`` clearances at each checked pose, metres.
      bucket: ``(2H, 3)`` bucket centre, metres; ``dump`` ``(2H,)`` its signed distance to the
        dump zone, metres.
      rock: ``(2H, 2)`` rock centre, horizontally, metres; ``rock_radius`` metres.
    """
    horizon = config.horizon
    arrived = dump < 0.0
    first = jnp.where(jnp.any(arrived), jnp.argmax(arrived), 2 * horizon)
    live = jnp.arange(2 * horizon) <= first  # the episode ends at arrival

    gap = jnp.maximum(dump, 0.0)
    ends = gap[1::2]
    progress = (
        config.min_weight * jnp.min(gap)
        + config.mean_weight * jnp.mean(ends)
        + config.final_weight * jnp.where(first < 2 * horizon, 0.0, ends[-1])
    )
    progress = style.aggressiveness * progress
    bonus = jnp.where(
        first < 2 * horizon,
        config.arrival_bonus + config.early_bonus * (2 * horizon - first) / 2.0,
        0.0,
    )

    margins = jnp.stack(
        [
            style.safety_margin if c in ("rock", "rover") else config.contact_margin
            for c in collision.COLLIDERS
        ]
    )
    shortfall = jnp.maximum(margins - clear, 0.0)
    clearance = (
        config.clearance_weight
        * jnp.sum(jnp.where(live[:, None], jnp.square(shortfall), 0.0))
        / 2.0
    )
    hit = jnp.any(live[:, None] & (clear < 0.0))

    # Side of the rock: signed radial offset of the bucket from the rock, horizontally.
    radial_bucket = jnp.linalg.norm(bucket[:, :2], axis=-1)
    radial_rock = jnp.linalg.norm(rock, axis=-1)
    near = jnp.linalg.norm(bucket[:, :2] - rock, axis=-1) - rock_radius
    wrong = jnp.maximum(-style.detour_side * (radial_bucket - radial_rock), 0.0)
    side = config.side_weight * jnp.mean(jnp.where(live & (near < config.side_range), wrong, 0.0))

    previous = jnp.concatenate([last_action[None], plan[:-1]])
    changes = config.change_cost * jnp.sum(plan != previous)
    return (
        progress - bonus + clearance + jnp.where(hit, config.collision_cost, 0.0) + side + changes
    )


def plan_cost_fn(env: Env, config: ExpertConfig = ExpertConfig()):
    """Build ``cost(style, plans, last_action, state) -> (K,)``, the cost of each plan.

    ``plans`` is ``(num_candidates, horizon)`` int32 in ``candidate_plans``' row order. The
    rollout checks each decision's end pose and its midpoint (the environment checks at its
    physics substeps); poses that several plans share are checked once (``_shared_poses``).
    """
    dt = env.config.decision_dt
    horizon = config.horizon
    distinct_plan, distinct_pose, source = _shared_poses(config)

    def checked_angles(plan, qpos):
        """``(2H, 3)`` joint angles: each decision's midpoint then its end, in time order."""

        def integrate(q, a):
            q_next, _ = hold_action(env, q, a, 1)
            return q_next, q_next

        _, q_end = jax.lax.scan(integrate, qpos, plan)  # (H, 3)
        q_start = jnp.concatenate([qpos[None], q_end[:-1]])
        return jnp.stack([(q_start + q_end) / 2, q_end], axis=1).reshape(2 * horizon, 3)

    def events(plans, qpos, scenario, heights, flatness, t0):
        """Clearances ``(K, 2H, len(COLLIDERS))``, bucket ``(K, 2H, 3)``, dump distance."""
        qs = jax.vmap(checked_angles, in_axes=(0, None))(plans, qpos)[distinct_plan, distinct_pose]
        times = t0 + dt * (jnp.arange(2 * horizon, dtype=jnp.float32) + 1.0) / 2.0
        poses = jax.tree.map(lambda x: x[distinct_pose], env.poses(scenario, times))
        points = arm_points(qs, env.arm)  # (U, 4, 3)
        clear = collision.arm_clearances(
            points, poses, heights, env.arm, env.objects, env.config.terrain, flatness
        )  # (U, len(COLLIDERS))
        bucket = points[:, 3]
        dump = collision.dump_sdf(bucket, poses, env.objects)
        rock = poses.rock_centre[:, :2]
        return clear[source], bucket[source], dump[source], rock[source], poses.rock_radius

    def cost(style: ExpertStyle, plans, last_action, state: State):
        found = events(
            plans, state.qpos, state.scenario, state.heights, state.flatness, env.time_s(state)
        )
        rock_radius = found[-1][0]
        one = functools.partial(_plan_cost, config)
        return jax.vmap(one, in_axes=(None, 0, None, 0, 0, 0, 0, None))(
            style, plans, last_action, *found[:-1], rock_radius
        )

    return cost


def expert_act_fn(env: Env, config: ExpertConfig = ExpertConfig()):
    """Build ``act(style, carry, state, key) -> (action, carry)``, the style an argument.

    The style is an argument, so one compiled function serves many styles (pass
    ``ExpertStyle`` with array fields, or vmap over them). The first action is drawn from the
    Boltzmann choice over the allowed ones, or, where the traced ``greedy`` holds, is the
    cheapest.
    """
    cost_fn = plan_cost_fn(env, config)

    def act(style: ExpertStyle, carry: ExpertCarry, state: State, key: jax.Array, greedy=False):
        k_plans, k_choice = jax.random.split(key)
        plans = candidate_plans(carry, k_plans, config)
        costs = cost_fn(style, plans, carry.last_action, state)
        first = plans[:, 0]
        allowed = state.allowed[first]
        costs = jnp.where(allowed, costs, jnp.inf)
        # Best plan per first action; a Boltzmann draw over the allowed first actions.
        per_action = jnp.where(first[None, :] == jnp.arange(NUM_ACTIONS)[:, None], costs, jnp.inf)
        best_cost = jnp.min(per_action, axis=1)  # (A,)
        best_plan = jnp.argmin(per_action, axis=1)  # (A,)
        feasible = jnp.isfinite(best_cost)
        temperature = style.temperature / style.aggressiveness
        shifted = best_cost - jnp.min(jnp.where(feasible, best_cost, jnp.inf))
        logits = jnp.where(feasible, -shifted / temperature, -jnp.inf)
        drawn = jax.random.categorical(k_choice, logits)
        drawn = jnp.where(greedy, jnp.argmax(logits), drawn).astype(jnp.int32)
        action = jnp.where(jnp.any(feasible), drawn, NOOP).astype(jnp.int32)
        noop_plan = jnp.full((config.horizon,), NOOP, jnp.int32)
        plan = jnp.where(jnp.any(feasible), plans[best_plan[action]], noop_plan)
        return action, ExpertCarry(plan=plan, last_action=action)

    return act


def expert_init(state: State, key: jax.Array, config: ExpertConfig = ExpertConfig()) -> ExpertCarry:
    """The carry at the start of an episode: an all-no-op warm start."""
    del state, key
    return ExpertCarry(
        plan=jnp.full((config.horizon,), NOOP, jnp.int32),
        last_action=jnp.asarray(NOOP, jnp.int32),
    )


@dataclasses.dataclass(frozen=True)
class ExpertPlanner:
    """The expert as a demonstrator's planner (``demonstrator.StyledAct``): its environment and
    static settings; the style and the decoding flag come per episode, traced."""

    env: Env
    config: ExpertConfig = ExpertConfig()

    def init(self, style: ExpertStyle, state: State, key: jax.Array, greedy) -> ExpertCarry:
        del style, greedy
        return expert_init(state, key, self.config)

    def act(self, style: ExpertStyle, carry: ExpertCarry, state: State, key: jax.Array, greedy):
        return expert_act_fn(self.env, self.config)(style, carry, state, key, greedy)


#: The expert as a family of demonstrators (``demos --policy expert --styles K``).
EXPERT = Demonstrator(
    name="expert",
    planner=ExpertPlanner,
    config=ExpertConfig(),
    default_style=ExpertStyle(),
    draw_styles=expert_styles,
    act_block=ACT_BLOCK,
)


def expert_policy(
    env: Env,
    styles: list[ExpertStyle] | None = None,
    config: ExpertConfig = ExpertConfig(),
    *,
    decoding: str = "sample",
    episode_greedy=None,
) -> Policy:
    """The expert as a ``Policy``: episode ``i`` is planned with ``styles[i % len(styles)]``
    (``[ExpertStyle()]`` when None).

    One compiled planner serves every style and both decodings (both are the episode's
    context, kept in the carry), and every list of styles: demonstrations from three styles and
    an evaluation of the default expert share one compiled rollout.
    """
    return styled_policy(
        EXPERT, env, styles, config, decoding=decoding, episode_greedy=episode_greedy
    )
