"""Which of a study's verdicts the statistics decide: the current rule against the earlier one.

    python -m experiments.compare_verdicts DIR/study.json

The current rule (``studies.study.report.verdicts``) tests each pair's success difference (and
path difference) against the seeds' and the episodes' variance and adjusts the verdicts' tests
together by Holm's method. The earlier rule read McNemar's test pooled over seeds at p < 0.05
(and the path difference's bootstrap interval of the pooled pairs), with no adjustment. Both read
the same record (its ``paired`` entries keep the pooled McNemar p and that interval), so the
difference between them is the statistics alone. Prints one line per verdict that differs and
writes nothing.
"""

from __future__ import annotations

import argparse
import copy
import json

from excavator_jax.studies.study import report


def earlier_direction(p: dict, kind: str = "success") -> int:
    """The earlier rule's direction of one test (+1 for the claim's side, -1 against, 0 none)."""
    if kind == "path":
        ci = p["joint_path_length_m"]["diff_ci95"]
        return 0 if ci is None else 1 if ci[1] < 0 else -1 if ci[0] > 0 else 0
    if p["mcnemar_p"] >= report.ALPHA:
        return 0
    return 1 if p["a_only"] > p["b_only"] else -1


def earlier_verdicts(record: dict) -> dict[tuple[str, str], str]:
    """``{(claim, mask): verdict}`` under the earlier rule."""
    return {
        (claim.claim, claim.mask): report._combine(
            [earlier_direction(p, claim.kind) for p in report._pairs_of(record, claim)]
        )
        for claim in report._claims(record)
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("study_json")
    args = parser.parse_args(argv)
    with open(args.study_json) as f:
        record = json.load(f)
    current = {
        (v["claim"], v["mask"]): v["verdict"] for v in report.verdicts(copy.deepcopy(record))
    }
    earlier = earlier_verdicts(record)
    changed = [key for key in current if current[key] != earlier.get(key)]
    for claim, mask in changed:
        print(f"{claim} ({mask}): {earlier.get((claim, mask))} -> {current[(claim, mask)]}")
    print(f"{len(changed)} of {len(current)} verdicts differ between the two rules")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
