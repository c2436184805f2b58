"""``experiments.compile_flags``: each setting's environment, and outcomes read and compared."""

from __future__ import annotations

from experiments import compile_flags

REPORT = """<?xml version="1.0" encoding="utf-8"?>
<testsuites><testsuite name="pytest">
<testcase classname="tests.test_a" name="test_one" time="0.1"/>
<testcase classname="tests.test_a" name="test_two" time="0.1"><failure message="x"/></testcase>
<testcase classname="tests.test_b" name="test_three" time="0.1"><skipped message="y"/></testcase>
</testsuite></testsuites>
"""


def test_a_setting_adds_to_the_callers_xla_flags_and_empties_the_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=2")
    env = compile_flags.environment(str(tmp_path), "llvm_disable_expensive_passes")
    assert env["XLA_FLAGS"] == (
        "--xla_force_host_platform_device_count=2 --xla_llvm_disable_expensive_passes=true"
    )
    cache = tmp_path / "cache_llvm_disable_expensive_passes"
    assert env["EXCAVATOR_JAX_CACHE"] == str(cache) and not any(cache.iterdir())
    default = compile_flags.environment(str(tmp_path), "default")
    assert default["XLA_FLAGS"] == "--xla_force_host_platform_device_count=2"
    assert "JAX_DISABLE_MOST_OPTIMIZATIONS" not in default


def test_test_outcomes_are_read_and_compared_test_by_test(tmp_path):
    report = tmp_path / "r.xml"
    report.write_text(REPORT)
    outcomes = compile_flags.test_outcomes(str(report))
    assert outcomes == {
        "tests.test_a::test_one": "passed",
        "tests.test_a::test_two": "failed",
        "tests.test_b::test_three": "skipped",
    }
    same = compile_flags.compare_tests(outcomes, dict(outcomes))
    assert same["same_outcomes"] and same["changed"] == []
    other = dict(outcomes, **{"tests.test_a::test_two": "passed"})
    changed = compile_flags.compare_tests(other, outcomes)
    assert not changed["same_outcomes"] and changed["changed"] == ["tests.test_a::test_two"]
    assert changed["not_passed"] == ["tests.test_b::test_three"]
