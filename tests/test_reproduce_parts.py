"""The reproduction's parts, unit by unit: its evaluation blocks and its report (the whole run is
``test_reproduce.py``'s)."""

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from excavator_jax.studies.reproduce.blocks import Block, family_chunk
from excavator_jax.studies.reproduce.report import report_markdown


@given(st.integers(1, 5_000), st.integers(1, 512))
def test_a_family_runs_in_as_few_equal_chunks_as_memory_allows(runs, chunk_size):
    chunk = family_chunk(runs, chunk_size)
    fewest = math.ceil(runs / (4 * chunk_size))  # chunks of at most 4 x chunk_size
    assert chunk <= 4 * chunk_size
    assert math.ceil(runs / chunk) == fewest
    assert chunk * fewest - runs < fewest  # a tail of less than one slot per chunk


def test_a_block_is_named_by_its_part_agent_and_decoding():
    block = Block("irl", "greedy", "lhs", np.zeros(5))
    assert block.n == 5 and block.stage == "lhs_irl_greedy"


def _summary(rate, lo, hi, path=None, n=30):
    return {
        "success_rate": rate,
        "success_ci95": [lo, hi],
        "path_length_m": {"mean": path, "sd": None if path is None else 1.25},
        "n_episodes": n,
        "collision_rate": 0.125,
        "timeout_rate": 1 - rate - 0.125,
        "decisions": {"median": 41.0},
        "mask": "oracle",
    }


RESULTS = {
    "protocol": {
        "train_episodes": 40,
        "eval_episodes": 30,
        "seed": 3,
        "styles": 3,
        "lhs_episodes": 64,
        "quick": True,
        "dynamics": "hydraulic",
    },
    "paper": {
        "irl": _summary(0.6, 0.42, 0.76, 15.5),
        "bc": _summary(0.2, 0.09, 0.38, 17.25),
        "expert": _summary(1.0, 0.89, 1.0, None),
    },
    "lhs": {"irl": _summary(0.75, 0.63, 0.84, 14.0, n=64)},
    "decoding": {
        "greedy": {
            "paper": {"irl": _summary(0.5, 0.33, 0.67)},
            "lhs": {"irl": _summary(0.25, 0.16, 0.37)},
        }
    },
    "fit": {
        "modules": [{"name": "targeted_placement", "distance": "euclidean", "objects": ["dump"]}],
        "posterior": {
            "r": {"mean": [0.875], "q05": [0.5], "q95": [0.99]},
            "gamma": {"mean": [0.625], "q05": [0.25], "q95": [0.75]},
        },
        "diagnostics": {
            "rhat_max": 1.0042,
            "ess_bulk_min": 812.4,
            "divergences": 0,
            "chains": 4,
            "warmup": 200,
            "samples": 1000,
        },
        "params": {"eta": 0.0123},
        "data": {"timesteps": 1580, "episodes": 40},
    },
    "bc_grid": {
        "best": {"dropout": 0.1},
        "table": [
            {
                "dropout": 0.1,
                "learning_rate": 0.001,
                "width": 64,
                "depth": 2,
                "val_loss": 0.51234,
                "val_accuracy": 0.8125,
            }
        ],
    },
    "timing_s": {"fit": 12.5, "total": 99.0},
    "versions": {"machine": "x86_64", "jax": "0.10.2"},
}


def test_the_report_states_the_run_s_numbers():
    report = report_markdown(RESULTS)
    lines = report.splitlines()
    assert lines[0] == "# excavator_jax reproduction report"
    assert "(quick run: reduced counts)." in report and "(seed 3)" in report
    assert "| IRL | 73 % | 60% [42%, 76%] | 15.71 (3.91) | 15.50 (1.25) |" in lines
    assert "| expert | – | 100% [89%, 100%] | – | – |" in lines  # no path without a success
    assert "| irl | 64 | 75% [63%, 84%] | 12.5% | 12.5% | 14.00 (1.25) | 41 |" in lines
    assert "| irl | greedy | 50% [33%, 67%] | 25% [16%, 37%] | 12.5% | 62.5% |" in lines
    assert "The excavator's dynamics: `hydraulic` (`--dynamics`)." in lines
    assert any("0.875 [0.500, 0.990]" in line and "0.625 [0.250, 0.750]" in line for line in lines)
    assert "η = 0.0123; R̂ max 1.0042, bulk ESS min 812" in report
    assert "| 0.1 | 0.001 | 64 | 2 | 0.5123 | 0.812 |" in lines
    assert "| total | 99.0 |" in lines and "Machine: x86_64; jax 0.10.2" in report
