"""The names and defaults the command line offers, importable without JAX.

``excavator-jax`` builds its parser from these before anything imports JAX, so ``--help`` and a
usage error answer at once and the command line can still choose its number of CPU devices. The
library's modules take them from here (``config.MASKS``, ``policy.DECODINGS``, ...), so the parser
and the library cannot disagree.
"""

from __future__ import annotations

__all__ = [
    "ACTIONS",
    "BENCH_COMPARISONS",
    "DECODINGS",
    "DYNAMICS",
    "GAMEPAD_DEAD_ZONE",
    "LOOKAHEADS",
    "MASKS",
    "MODULE_NAMES",
    "NOOP",
    "NUM_ACTIONS",
    "OVERHEAD_SECONDS",
    "SPEC_HELP",
]

#: The discrete actions, in index order (``env.ACTIONS``).
ACTIONS: tuple[str, ...] = (
    "boom_up",
    "boom_down",
    "stick_in",
    "stick_out",
    "swing_left",
    "swing_right",
    "no_op",
)
NUM_ACTIONS: int = len(ACTIONS)
NOOP: int = ACTIONS.index("no_op")

#: The action-mask variants (``EnvConfig.mask``), from the most to the least protective:
#:
#: * ``"oracle"``: joint ranges and every collider, the rover at its true future position;
#: * ``"no_rover"``: the rover is not masked (avoiding it is the agent's job);
#: * ``"no_obstacles"``: neither the rock nor the rover is masked (the obstacles of the paper's
#:   modules are left to the agent); joint ranges, truck and terrain still are;
#: * ``"limits"``: joint ranges only.
MASKS: tuple[str, ...] = ("oracle", "no_rover", "no_obstacles", "limits")

#: The machines (``EnvConfig.dynamics``): ``"servo"``, the paper's kinematic machine (gravity
#: compensated, stiff velocity servos: the arm moves at the commanded speed), and
#: ``"hydraulic"``, gravity acting on the arm, valve lag and the drives' flow and pressure limits
#: (``sim.hydraulics``).
DYNAMICS: tuple[str, ...] = ("servo", "hydraulic")

#: How the lookahead rolls each action's future (``LookaheadConfig.rollout``): at the commanded
#: speed (``"kinematic"``, exact on the servo machine) or through the machine's dynamics,
#: ``mjx.step`` from the current joint angles, rates and valve states (``"dynamic"``).
LOOKAHEADS: tuple[str, ...] = ("kinematic", "dynamic")

#: How a policy turns scores into an action: the best allowed one, or a draw from their softmax.
DECODINGS: tuple[str, ...] = ("greedy", "sample")

#: Policy specs understood by ``runs.registry.policy_from_spec`` (and the command line's ``--policy``).
SPEC_HELP = "random | expert | human | irl:FIT.json | bc:DIR"

#: The names of ``modules.available_modules()``, in its order (``fit --modules`` takes them).
MODULE_NAMES: tuple[str, ...] = (
    "obstacle_avoidance",
    "targeted_placement",
    "joint_limits",
    "body",
    "progress",
    "truck_clearance",
    "path_placement",
)

#: The comparisons of ``excavator-jax bench``, in the order they run (``suite.COMPARISONS``;
#: ``--only`` takes them).
BENCH_COMPARISONS: tuple[str, ...] = ("eval_irl", "nuts", "env", "scaling")

#: Seconds of overhead view before the teleoperator takes control (the paper's five seconds).
OVERHEAD_SECONDS = 5.0

#: Gamepad stick deflection (of 1) below which a stick counts as centred.
GAMEPAD_DEAD_ZONE = 0.25
