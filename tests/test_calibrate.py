"""Simulation-based calibration: the command writes the whole ``C.json`` contract and the figure."""

import functools
import json
import math

import numpy as np
import pytest

from excavator_jax.apps.cli import main
from excavator_jax.studies import calibrate

#: Tiny sizes: the command's stages and outputs, not a calibration.
TINY = dict(draws=9, bins=5, chains=2, warmup=40, samples=30, pad_to=64)


@pytest.mark.slow
def test_calibrate_writes_the_contract_and_the_rank_histograms(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(
        calibrate, "CalibrateConfig", functools.partial(calibrate.CalibrateConfig, **TINY)
    )
    out = str(tmp_path / "C.json")
    assert main(["calibrate", "--n", "3", "--episodes", "2", "--seed", "1", "--out", out]) == 0
    record = json.loads(open(out).read())
    assert list(record)[:6] == ["n", "draws", "ranks", "uniformity_p", "coverage90", "timing_s"]
    assert record["n"] == 3 and record["draws"] == 9 and record["episodes"] == 2
    names = ["r[0]", "r[1]", "gamma[0]", "gamma[1]", "eta"]
    for key in ("ranks", "uniformity_p", "coverage90"):
        assert list(record[key]) == names, key
    for name in names:
        ranks = record["ranks"][name]
        assert len(ranks) == 3 and all(isinstance(r, int) and 0 <= r <= 9 for r in ranks)
        assert 0.0 <= record["uniformity_p"][name] <= 1.0
        assert record["coverage90"][name] in (0.0, 1 / 3, 2 / 3, 1.0)
    # r lies on the simplex: the rank of r[1] mirrors r[0]'s
    assert [9 - r for r in record["ranks"]["r[0]"]] == record["ranks"]["r[1]"]
    timing = record["timing_s"]
    assert set(timing) == {"simulate", "features", "compile", "fits", "total"}
    assert all(math.isfinite(v) and v >= 0 for v in timing.values())
    thetas = record["thetas"]
    np.testing.assert_allclose(np.sum(thetas["r"], axis=1), 1.0, rtol=1e-5)
    assert np.all(np.asarray(thetas["gamma"]) < 1) and np.all(np.asarray(thetas["eta"]) > 0)
    png = tmp_path / "C_ranks.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "wrote" in capsys.readouterr().out


def test_ranks_are_counted_below_the_truth():
    """The rank statistic on its own: draws below the truth, binned in equal widths."""
    record = {"ranks": {"x": [0, 9, 5]}, "uniformity_p": {"x": 1.0}, "bins": 5, "n": 3}
    assert np.bincount(np.asarray(record["ranks"]["x"]) * 5 // 10, minlength=5).tolist() == [
        1,
        0,
        1,
        0,
        1,
    ]


@pytest.mark.parametrize(
    ("field", "value"), [("n", 0), ("draws", 10), ("bins", 0), ("samples", 10)]
)
def test_bad_configurations_are_input_errors(field, value):
    with pytest.raises(ValueError, match=field if field != "samples" else "draws"):
        calibrate.CalibrateConfig(
            **{**TINY, field: value, **({"draws": 99} if field == "samples" else {})}
        )
