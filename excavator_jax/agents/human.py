"""A human-like demonstrator: an operator the modular-IRL model does not mirror.

The expert (``excavator_jax.agents.expert``) plans with what the IRL agent knows: the present state, the
rover's true future, and a cost close to the target module's feature. This demonstrator keeps
the habits an operator shows and the IRL model has no term for:

* **reaction delay**: it plans from the joint angles and the rover it saw ``reaction_delay``
  decisions ago (kept in its carry), as if no time had passed since;
* **a noisy picture of the rover**: its estimate of the rover's speed and heading is off by an
  error drawn once per episode (``speed_noise``, ``heading_noise``); it extrapolates the rover's
  last seen position with that estimate, where the IRL lookahead uses the true path;
* **joystick persistence**: it holds an action for at least ``min_hold`` decisions and keeps
  holding it unless switching is cheaper by more than ``switch_threshold`` (or the held action
  is refused by the machine's mask): long runs of one action, few switches;
* **the safest and farthest route** (the paper's Figure 3): a wide berth around the rock and the
  rover (``safety_margin``, metres), and the bucket lifted ``lift_height`` above the rock's top
  while passing near it — "lift, swing, lower", where the IRL agent swings around at the height
  it is at;
* **occasional pauses**: at a rate of ``pause_rate`` per decision it lets go of the joystick for
  a few decisions (``pause_length`` on average); otherwise it does not keep still for long
  (``HumanConfig.impatience``).

It plans with a small set of joystick-like candidates ("hold a for k decisions, then b"), rolled
out with ``env.hold_action`` and scored with ``collision``'s clearances against the believed
scene; it never computes the lookahead features or a softmax of discounted distances.

Decoding: ``"sample"`` (the default) is the operator above; ``"greedy"`` is the same operator
without anything drawn at random: no pauses and exact rover estimates (the delay, the
persistence and the route preference stay). The styles (:class:`HumanStyle`) and the decoding
are traced per-episode contexts, as the expert's (``demonstrator.styled_policy``):
:func:`human_styles` draws ``k`` distinct styles, and one compiled rollout serves any list of
them under either decoding.
"""

from __future__ import annotations

import dataclasses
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

#: Episodes whose plans are scored together (``Policy.act_block``), as the expert's: blocks of 8
#: keep the candidates' intermediates in the CPU's caches, and blocks of finished episodes are
#: skipped (``experiments/bench_act_block.py --agent human`` measures the block size).
ACT_BLOCK = 8

__all__ = [
    "ACT_BLOCK",
    "HUMAN",
    "HumanCarry",
    "HumanConfig",
    "HumanPlanner",
    "HumanStyle",
    "human_policy",
    "human_styles",
]


@struct.dataclass
class HumanStyle:
    """One operator's habits (a pytree: styles are traced per-episode contexts).

    Attributes:
      reaction_delay: decisions between what it sees and what it acts on (a whole number,
        0 to ``HumanConfig.max_delay``).
      min_hold: decisions it holds an action before it considers another (whole number).
      switch_threshold: cost advantage (about metres of distance to the dump area) another
        action needs over the held one before it switches.
      safety_margin: metres of clearance from the rock and the rover below which a route is
        penalised.
      lift_height: metres above the rock's top it wants the bucket while near the rock.
      speed_noise: relative standard deviation of its rover-speed estimate.
      heading_noise: standard deviation of its rover-heading estimate, radians.
      pause_rate: probability per decision of letting go of the joystick.
      pause_length: mean decisions of a pause.
    """

    reaction_delay: float = 2.0
    min_hold: float = 3.0
    switch_threshold: float = 0.3
    safety_margin: float = 1.5
    lift_height: float = 1.0
    speed_noise: float = 0.2
    heading_noise: float = 0.2
    pause_rate: float = 0.02
    pause_length: float = 4.0


@dataclasses.dataclass(frozen=True)
class HumanConfig:
    """Static settings of the operator's planning (sizes and weights; metres and decisions).

    Attributes:
      horizon: decisions of each candidate plan.
      switch_steps: switch points k of the "hold a for k, then b" candidates.
      max_delay: longest reaction delay a style may ask for (the carry's memory).
      min_weight, mean_weight: per metre of the route still to go (:func:`route_to_go`): its
        minimum along the plan, and its mean over the plan's decisions (getting on with it:
        without it, or with a weight on the plan's last value, the plan that waits and then
        moves can win at every decision, forever).
      approach_arc: metres of swing arc before the dump area over which the route comes down
        from its safe height.
      climb_weight: per metre of height between the bucket and the route.
      arrival_bonus: cost removed when the plan's bucket enters the dump area.
      early_bonus: further cost removed per decision of the horizon left at arrival.
      clearance_weight: per square metre of clearance below the margins, per decision.
      contact_margin: metres kept from the truck, the terrain and the machine's body.
      collision_cost: cost of a plan that penetrates any collider before it arrives.
      impatience: cost added to keeping still per decision it has already kept still (up to
        ``horizon`` decisions): an operator at rest soon moves again, even where every move
        looks slightly worse (beside the truck, or waiting for a plan that waits).
    """

    horizon: int = 12
    switch_steps: tuple[int, ...] = (3, 6)
    max_delay: int = 4
    min_weight: float = 1.0
    mean_weight: float = 1.0
    approach_arc: float = 2.0
    climb_weight: float = 1.0
    arrival_bonus: float = 10.0
    early_bonus: float = 0.5
    clearance_weight: float = 10.0
    contact_margin: float = 0.15
    collision_cost: float = 1000.0
    impatience: float = 0.2

    @property
    def plans(self) -> np.ndarray:
        """``(A * A * len(switch_steps), horizon)`` int32: hold a for k decisions, then b."""
        h = np.arange(self.horizon)
        rows = [
            np.where(h < k, a, b)
            for a in range(NUM_ACTIONS)
            for b in range(NUM_ACTIONS)
            for k in self.switch_steps
        ]
        return np.stack(rows).astype(np.int32)


class HumanCarry(NamedTuple):
    """The operator's memory over one episode.

    Attributes:
      seen: ``(max_delay + 1, 3)`` joint angles of the last decisions, newest first, radians.
      held: int32, the action on the joystick.
      held_for: int32, decisions it has been held.
      pause_left: int32, decisions of the current pause still to come.
      rover_speed: its estimate of the rover's speed, m/s.
      rover_heading: its estimate of the rover's heading, radians.
    """

    seen: jax.Array
    held: jax.Array
    held_for: jax.Array
    pause_left: jax.Array
    rover_speed: jax.Array
    rover_heading: jax.Array


def human_styles(k: int, seed: int) -> list[HumanStyle]:
    """``k`` distinct operator styles, the same for the same ``seed``.

    Reaction delays cycle through 1, 2, 3 decisions and holds through 2, 3, 4 from random
    starts; switch thresholds are drawn in [0.1, 0.5], margins in [1.0, 2.0] m, lift heights in
    [0.5, 1.5] m, speed noise in [0.1, 0.3], heading noise in [0.1, 0.3] rad, pause rates in
    [0.01, 0.04] per decision and pause lengths in [3, 6] decisions.
    """
    if int(k) != k or k < 1:
        raise InputError(f"k: expected a positive integer number of styles, got {k!r}")
    k = int(k)
    rng = np.random.default_rng(seed)
    delay = (np.arange(k) + rng.integers(3)) % 3 + 1
    hold = (np.arange(k) + rng.integers(3)) % 3 + 2
    u = lambda lo, hi: rng.uniform(lo, hi, k)
    threshold, margin, lift = u(0.1, 0.5), u(1.0, 2.0), u(0.5, 1.5)
    speed, heading, rate, length = u(0.1, 0.3), u(0.1, 0.3), u(0.01, 0.04), u(3.0, 6.0)
    return [
        HumanStyle(
            reaction_delay=float(delay[i]),
            min_hold=float(hold[i]),
            switch_threshold=float(threshold[i]),
            safety_margin=float(margin[i]),
            lift_height=float(lift[i]),
            speed_noise=float(speed[i]),
            heading_noise=float(heading[i]),
            pause_rate=float(rate[i]),
            pause_length=float(length[i]),
        )
        for i in range(k)
    ]


def believed_scenario(scenario, carry: HumanCarry, seen_s: jax.Array):
    """The scene as the operator pictures it: the rover last seen at ``seen_s`` seconds, moving
    on with the estimated speed and heading (everything else as it is)."""
    heading = scenario.rover_heading
    seen_xy = scenario.rover_xy + scenario.rover_speed * seen_s * jnp.stack(
        [jnp.cos(heading), jnp.sin(heading)]
    )
    guess = carry.rover_speed * jnp.stack(
        [jnp.cos(carry.rover_heading), jnp.sin(carry.rover_heading)]
    )
    return scenario.replace(
        rover_xy=seen_xy - guess * seen_s,
        rover_speed=carry.rover_speed,
        rover_heading=carry.rover_heading,
    )


def route_to_go(env: Env, config: HumanConfig, style: HumanStyle, qpos, bucket, poses):
    """``(...)`` metres: how far the bucket still is from the dump area along the operator's route.

    The route is "lift, swing, lower": the swing arc still to go (the swing angle to the dump
    area's bearing, times the mean radius), the radial gap, and the height gap to the route's
    safe height — above the rock's top by ``lift_height`` and at least the dump area's height —
    which eases to the dump area's height over the last ``approach_arc`` metres of arc.

    Args:
      qpos: ``(..., 3)`` joint angles; bucket: ``(..., 3)`` its centre; poses: the scene there.
    """
    dump = poses.truck_centre + collision.rotate_z(
        jnp.asarray(env.objects.dump_centre), poses.truck_yaw
    )
    radius_dump = jnp.linalg.norm(dump[..., :2], axis=-1)
    radius = jnp.linalg.norm(bucket[..., :2], axis=-1)
    bearing = jnp.arctan2(dump[..., 1], dump[..., 0])
    arc = jnp.abs(bearing - qpos[..., 0]) * (radius + radius_dump) / 2.0
    rock_top = poses.rock_centre[..., 2] + poses.rock_radius
    safe = jnp.maximum(rock_top + style.lift_height, dump[..., 2])
    far = jnp.clip(arc / config.approach_arc, 0.0, 1.0)
    need = dump[..., 2] + (safe - dump[..., 2]) * far
    height = jnp.abs(need - bucket[..., 2])
    return arc + jnp.abs(radius_dump - radius) + config.climb_weight * height


def plan_cost_fn(env: Env, config: HumanConfig = HumanConfig()):
    """``cost(style, plan, qpos, time_s, scenario, heights, flatness) -> ()``: one plan's cost.

    The plan ``(horizon,)`` is rolled out from ``qpos`` at ``time_s`` seconds in ``scenario``
    (the believed one); each decision's midpoint and end are checked.
    """
    dt = env.config.decision_dt
    n = 2 * config.horizon
    margins_of = lambda style: jnp.stack(
        [
            style.safety_margin if c in ("rock", "rover") else config.contact_margin
            for c in collision.COLLIDERS
        ]
    )

    def cost(style: HumanStyle, plan, qpos, time_s, scenario, heights, flatness):
        def integrate(q, a):
            q_next, _ = hold_action(env, q, a, 1)
            return q_next, q_next

        _, q_end = jax.lax.scan(integrate, qpos, plan)  # (H, 3)
        q_start = jnp.concatenate([qpos[None], q_end[:-1]])
        qs = jnp.stack([(q_start + q_end) / 2, q_end], axis=1).reshape(n, 3)
        times = time_s + dt * (jnp.arange(n, dtype=jnp.float32) + 1.0) / 2.0
        points = arm_points(qs, env.arm)  # (2H, 4, 3)
        poses = env.poses(scenario, times)
        clear = collision.arm_clearances(
            points, poses, heights, env.arm, env.objects, env.config.terrain, flatness
        )  # (2H, len(COLLIDERS))
        bucket = points[:, 3]
        dump = collision.dump_sdf(bucket, poses, env.objects)
        arrived = dump < 0.0
        first = jnp.where(jnp.any(arrived), jnp.argmax(arrived), n)
        live = jnp.arange(n) <= first
        route = route_to_go(env, config, style, qs, bucket, poses)
        ends = jnp.where(live, route, 0.0)[1::2]  # arrived: nothing more to go
        progress = config.min_weight * jnp.min(route) + config.mean_weight * jnp.mean(ends)
        bonus = jnp.where(
            first < n, config.arrival_bonus + config.early_bonus * (n - first) / 2.0, 0.0
        )
        shortfall = jnp.maximum(margins_of(style) - clear, 0.0)
        safety = (
            config.clearance_weight
            * jnp.sum(jnp.where(live[:, None], jnp.square(shortfall), 0.0))
            / 2.0
        )
        hit = jnp.any(live[:, None] & (clear < 0.0))
        return progress - bonus + safety + jnp.where(hit, config.collision_cost, 0.0)

    return cost


def human_init(
    style: HumanStyle, state: State, key: jax.Array, config: HumanConfig, greedy
) -> HumanCarry:
    """The carry at the start of an episode: the start pose seen, no action held, and the
    episode's rover estimate (drawn when sampling; exact where the traced ``greedy`` holds)."""
    scenario = state.scenario
    k_speed, k_heading = jax.random.split(key)
    noisy_speed = scenario.rover_speed * (1.0 + style.speed_noise * jax.random.normal(k_speed))
    noisy_heading = scenario.rover_heading + style.heading_noise * jax.random.normal(k_heading)
    speed = jnp.where(greedy, scenario.rover_speed, noisy_speed)
    heading = jnp.where(greedy, scenario.rover_heading, noisy_heading)
    return HumanCarry(
        seen=jnp.broadcast_to(state.qpos, (config.max_delay + 1, 3)),
        held=jnp.asarray(NOOP, jnp.int32),
        held_for=jnp.asarray(2**20, jnp.int32),  # free to choose at the first decision
        pause_left=jnp.zeros((), jnp.int32),
        rover_speed=jnp.maximum(speed, 0.0).astype(jnp.float32),
        rover_heading=jnp.asarray(heading, jnp.float32),
    )


def human_act_fn(env: Env, config: HumanConfig = HumanConfig()):
    """Build ``act(style, carry, state, key, greedy) -> (action, carry)``, the style and the
    decoding flag arguments: where the traced ``greedy`` holds, the operator never pauses."""
    cost_fn = plan_cost_fn(env, config)
    plans = jnp.asarray(config.plans)
    first = plans[:, 0]
    owns = first[None, :] == jnp.arange(NUM_ACTIONS)[:, None]  # (A, plans)

    def act(style: HumanStyle, carry: HumanCarry, state: State, key: jax.Array, greedy=False):
        seen = jnp.concatenate([state.qpos[None], carry.seen[:-1]])
        delay = jnp.clip(jnp.asarray(style.reaction_delay).astype(jnp.int32), 0, config.max_delay)
        delay = jnp.minimum(delay, state.t)
        seen_s = (state.t - delay).astype(jnp.float32) * env.config.decision_dt
        scenario = believed_scenario(state.scenario, carry, seen_s)
        costs = jax.vmap(cost_fn, in_axes=(None, 0, None, None, None, None, None))(
            style, plans, seen[delay], seen_s, scenario, state.heights, state.flatness
        )
        # The machine refuses what its mask forbids now, whatever the operator saw.
        costs = jnp.where(state.allowed[first], costs, jnp.inf)
        per_action = jnp.min(jnp.where(owns, costs[None, :], jnp.inf), axis=1)  # (A,)
        idle = jnp.where(carry.held == NOOP, jnp.minimum(carry.held_for, config.horizon), 0)
        per_action = per_action.at[NOOP].add(config.impatience * idle)
        best = jnp.argmin(per_action).astype(jnp.int32)
        held_cost = per_action[carry.held]
        forced = ~jnp.isfinite(held_cost)
        ready = carry.held_for >= jnp.asarray(style.min_hold).astype(jnp.int32)
        better = held_cost - per_action[best] > style.switch_threshold
        chosen = jnp.where(forced | (ready & better), best, carry.held)

        k_pause, k_length = jax.random.split(key)
        start = (carry.pause_left == 0) & (jax.random.uniform(k_pause) < style.pause_rate)
        length = 1 + jnp.floor(
            jax.random.uniform(k_length) * (2.0 * style.pause_length - 1.0)
        ).astype(jnp.int32)
        pause_left = jnp.where(start & ~jnp.asarray(greedy), length, carry.pause_left)
        pausing = pause_left > 0
        action = jnp.where(pausing, NOOP, chosen).astype(jnp.int32)
        held_for = jnp.where(action == carry.held, carry.held_for + 1, 1)
        return action, carry._replace(
            seen=seen,
            held=action,
            held_for=held_for.astype(jnp.int32),
            pause_left=jnp.maximum(pause_left - 1, 0).astype(jnp.int32),
        )

    return act


@dataclasses.dataclass(frozen=True)
class HumanPlanner:
    """The operator as a demonstrator's planner (``demonstrator.StyledAct``): its environment
    and static settings; the style and the decoding flag come per episode, traced."""

    env: Env
    config: HumanConfig = HumanConfig()

    def init(self, style: HumanStyle, state: State, key: jax.Array, greedy) -> HumanCarry:
        return human_init(style, state, key, self.config, greedy)

    def act(self, style: HumanStyle, carry: HumanCarry, state: State, key: jax.Array, greedy):
        return human_act_fn(self.env, self.config)(style, carry, state, key, greedy)


#: The human-like operator as a family of demonstrators (``demos --policy human --styles K``).
HUMAN = Demonstrator(
    name="human",
    planner=HumanPlanner,
    config=HumanConfig(),
    default_style=HumanStyle(),
    draw_styles=human_styles,
    act_block=ACT_BLOCK,
)


def human_policy(
    env: Env,
    styles: list[HumanStyle] | None = None,
    config: HumanConfig = HumanConfig(),
    *,
    decoding: str = "sample",
    episode_greedy=None,
) -> Policy:
    """The operator as a ``Policy``: episode ``i`` is driven with ``styles[i % len(styles)]``
    (``[HumanStyle()]`` when None); every list of styles and both decodings share one compiled
    rollout."""
    return styled_policy(
        HUMAN, env, styles, config, decoding=decoding, episode_greedy=episode_greedy
    )
