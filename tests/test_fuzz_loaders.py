"""Property tests: the loaders and the policy-spec parser either load or raise one ``ValueError``.

Valid files are mutated at random (truncated, bytes overwritten, arrays replaced by others of
random dtype and shape, NaN or inf planted, keys dropped, versions changed); whatever comes out,
the only exception allowed is a ``ValueError`` with a non-empty one-line message. Nothing here
compiles: the loaders are pure numpy and the policies are built, never run.
"""

from __future__ import annotations

import json
import os
import shutil

import hypothesis.extra.numpy as hnp
import numpy as np
import pytest
from flax import nnx
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from excavator_jax.agents import bc
from excavator_jax.core import fileio
from excavator_jax.irl.inference import theta_from_json
from excavator_jax.irl.modules import default_modules, module_to_dict
from excavator_jax.runs import demos, registry
from excavator_jax.sim.env import OBS_SIZE
from excavator_jax.sim.scenarios import FIELDS, load_scenarios, save_scenarios

FUZZ = settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True
)


@pytest.fixture(scope="module")
def files(tmp_path_factory, scenarios, still_demos):
    root = tmp_path_factory.mktemp("fuzz")
    paths = {"scenarios": str(root / "s.npz"), "demos": str(root / "d.npz"), "bc": root / "bc"}
    save_scenarios(paths["scenarios"], scenarios[:2])
    demos.save_demos(paths["demos"], still_demos)
    model = bc.MLP(OBS_SIZE, width=4, depth=1, rngs=nnx.Rngs(0))
    bc.save_bc(model, bc.BCConfig(width=4, depth=1), paths["bc"])
    paths["work"] = root / "work"
    paths["work"].mkdir()
    return paths


def loads_or_one_clear_error(load, *args):
    """Call ``load``; a ``ValueError`` must carry a non-empty one-line message."""
    try:
        return load(*args)
    except ValueError as err:
        message = str(err)
        assert message.strip() and "\n" not in message, repr(message)
        return None


# --------------------------------------------------------------------------------------------
# Byte-level damage
# --------------------------------------------------------------------------------------------

damage = st.one_of(
    st.tuples(st.just("truncate"), st.floats(0.0, 1.0)),
    st.tuples(
        st.just("overwrite"),
        st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(0, 255)), min_size=1, max_size=8),
    ),
)


def _damaged(data: bytes, how) -> bytes:
    kind, arg = how
    if kind == "truncate":
        return data[: int(arg * len(data))]
    data = bytearray(data)
    for where, byte in arg:
        data[min(int(where * len(data)), len(data) - 1)] = byte
    return bytes(data)


@pytest.mark.parametrize("kind", ["scenarios", "demos"])
@FUZZ
@given(how=damage)
def test_damaged_npz_files(files, kind, how):
    load = {"scenarios": load_scenarios, "demos": demos.load_demos}[kind]
    path = os.path.join(files["work"], f"damaged_{kind}.npz")
    with open(files[kind], "rb") as f:
        data = f.read()
    with open(path, "wb") as f:
        f.write(_damaged(data, how))
    loads_or_one_clear_error(load, path)


# --------------------------------------------------------------------------------------------
# Array-level damage: keys dropped, arrays of other dtypes and shapes, NaN and inf, versions
# --------------------------------------------------------------------------------------------

DTYPES = st.sampled_from(
    ["bool", "int8", "int32", "int64", "uint8", "uint64", "float16", "float32", "float64"]
    + ["complex64", "<U3", "S2", "m8[s]", "M8[D]"]
)
random_arrays = hnp.arrays(DTYPES, hnp.array_shapes(min_dims=0, max_dims=3, max_side=4))


def array_edits(keys):
    key = st.sampled_from(sorted(keys))
    return st.lists(
        st.one_of(
            st.tuples(st.just("drop"), key, st.none()),
            st.tuples(st.just("replace"), key, random_arrays),
            st.tuples(st.just("cast"), key, DTYPES),
            st.tuples(st.just("plant"), key, st.sampled_from([np.nan, np.inf, -np.inf, 1e30, -1])),
        ),
        min_size=1,
        max_size=3,
    )


def _edited(arrays: dict, edits) -> dict:
    arrays = dict(arrays)
    for kind, key, arg in edits:
        if key not in arrays:
            continue
        if kind == "drop":
            del arrays[key]
        elif kind == "replace":
            arrays[key] = arg
        elif kind == "cast":
            try:
                with np.errstate(invalid="ignore", over="ignore"):
                    arrays[key] = arrays[key].astype(arg)
            except (TypeError, ValueError):
                pass  # not castable: no edit
        else:
            value = np.array(arrays[key])
            if value.size and value.dtype.kind in "fiu":
                try:
                    value.reshape(-1)[value.size // 2] = arg
                except (ValueError, OverflowError):
                    pass  # NaN into integers: no edit
                arrays[key] = value
    return arrays


def _npz_keys(path):
    with np.load(path) as data:
        return dict(data)


SCENARIO_KEYS = ["format_version", *FIELDS]


@FUZZ
@given(edits=array_edits(SCENARIO_KEYS))
def test_edited_scenario_files(files, edits):
    path = os.path.join(files["work"], "edited_scenarios.npz")
    np.savez(path, **_edited(_npz_keys(files["scenarios"]), edits))
    loads_or_one_clear_error(load_scenarios, path)


DEMO_KEYS = [*demos._ARRAYS, "meta_json", "scenario.rock_xy", "scenario.start_qpos"]
meta_values = st.one_of(
    st.integers(),
    st.floats(),
    st.text(max_size=4),
    st.none(),
    st.booleans(),
    st.lists(st.integers(), max_size=2),
)


@FUZZ
@given(edits=array_edits(DEMO_KEYS), version=st.one_of(st.none(), meta_values))
def test_edited_demo_files(files, edits, version):
    arrays = _edited(_npz_keys(files["demos"]), edits)
    if version is not None and "meta_json" in arrays:
        try:
            meta = json.loads(str(arrays["meta_json"]))
            arrays["meta_json"] = np.asarray(json.dumps(dict(meta, format_version=version)))
        except (ValueError, TypeError):
            pass  # meta_json already replaced by something else
    path = os.path.join(files["work"], "edited_demos.npz")
    np.savez(path, **arrays)
    loads_or_one_clear_error(demos.load_demos, path)


# --------------------------------------------------------------------------------------------
# JSON: fit records and BC checkpoint configurations
# --------------------------------------------------------------------------------------------

json_values = st.recursive(
    st.one_of(
        st.none(),
        st.booleans(),
        st.integers(),
        st.floats(allow_nan=True, allow_infinity=True),
        st.text(max_size=6),
    ),
    lambda inner: st.one_of(
        st.lists(inner, max_size=3), st.dictionaries(st.text(max_size=6), inner, max_size=3)
    ),
    max_leaves=8,
)

GOOD_FIT = {
    "modules": [module_to_dict(m) for m in default_modules()],
    "params": {"r": [0.3, 0.7], "gamma": [0.5, 0.9], "eta": 0.1},
}


def _paths_of(obj, prefix=()):
    yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _paths_of(v, (*prefix, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _paths_of(v, (*prefix, i))


def json_edits(good):
    paths = [p for p in _paths_of(good) if p]
    return st.lists(
        st.tuples(st.sampled_from(paths), st.one_of(st.just("drop"), json_values)),
        min_size=1,
        max_size=3,
    )


def _json_edited(good, edits):
    obj = json.loads(json.dumps(good))
    for path, value in edits:
        parent = obj
        try:
            for k in path[:-1]:
                parent = parent[k]
            if value == "drop":
                del parent[path[-1]]
            else:
                parent[path[-1]] = value
        except (KeyError, IndexError, TypeError):
            pass  # an earlier edit removed or replaced the path
    return obj


@FUZZ
@given(edits=json_edits(GOOD_FIT))
def test_edited_fit_records(edits):
    loads_or_one_clear_error(theta_from_json, _json_edited(GOOD_FIT, edits))


@FUZZ
@given(record=json_values)
def test_arbitrary_json_as_a_fit_record(record):
    loads_or_one_clear_error(theta_from_json, record)


@FUZZ
@given(edits=st.data())
def test_edited_bc_configs(files, edits):
    folder = os.path.join(files["work"], "bc")
    if not os.path.isdir(folder):
        shutil.copytree(files["bc"], folder)
    with open(os.path.join(files["bc"], "config.json")) as f:
        good = json.load(f)
    meta = _json_edited(good, edits.draw(json_edits(good)))
    fileio.write_json(os.path.join(folder, "config.json"), meta)
    loads_or_one_clear_error(bc.load_bc, folder)


# --------------------------------------------------------------------------------------------
# Policy specs
# --------------------------------------------------------------------------------------------


@FUZZ
@given(
    spec=st.one_of(
        st.text(max_size=12),
        st.builds(
            lambda kind, rest: kind + rest,
            st.sampled_from(["irl:", "bc:", "random", "expert", "random:", "irl", ":"]),
            st.text(max_size=12),
        ),
    )
)
def test_random_policy_specs(env, spec):
    policy = loads_or_one_clear_error(registry.policy_from_spec, spec, env)
    assert policy is None or spec in ("random", "expert")


@FUZZ
@given(content=st.one_of(st.binary(max_size=40), json_values.map(json.dumps)))
def test_policy_spec_files_of_any_content(files, env, content):
    path = os.path.join(files["work"], "spec.json")
    with open(path, "wb" if isinstance(content, bytes) else "w") as f:
        f.write(content)
    policy = loads_or_one_clear_error(registry.policy_from_spec, f"irl:{path}", env)
    assert policy is None or policy.name == "irl"
