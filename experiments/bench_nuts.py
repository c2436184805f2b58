"""NUTS on the modular-IRL posterior at full size, BlackJAX against NumPyro, outside the bench.

The comparison of ``excavator-jax bench --only nuts`` (``excavator_jax.studies.bench.nuts``: the
synthetic log density and the real fit's), run alone with its own repeats and printed as JSON
beside the NumPyro settings and the load average. Needs NumPyro (``pip install -e ".[bench]"``).

    python -m experiments.bench_nuts [--repeats 3] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
from dataclasses import asdict

from excavator_jax.studies.bench.nuts import (
    NUMPYRO_SETTINGS,
    NutsConfig,
    fit_pair,
    require_numpyro,
    synthetic_pair,
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=NutsConfig.repeats)
    parser.add_argument("--json", default=None, help="also write the figures to this file")
    args = parser.parse_args()
    require_numpyro()
    config = NutsConfig(repeats=args.repeats)
    report = {
        "config": asdict(config),
        "numpyro": NUMPYRO_SETTINGS,
        "load_average_start": list(os.getloadavg()),
        "nuts": synthetic_pair(config),
        "nuts_fit": fit_pair(config),
        "load_average_end": list(os.getloadavg()),
    }
    print(json.dumps(report, indent=2))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=2)


if __name__ == "__main__":
    main()
