"""Modules are validated data with a JSON round trip."""

import json
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from excavator_jax.core.errors import InputError
from excavator_jax.irl.dataset import DISTANCE_OBJECTS, DISTANCES, OBJECTS
from excavator_jax.irl.modules import Module, default_modules, module_from_dict, module_to_dict


def test_default_modules_are_the_papers_two():
    avoid, place = default_modules()
    assert avoid == Module("obstacle_avoidance", ("rock", "rover"), -1.0, "temporal")
    assert place == Module("targeted_placement", ("dump",), 1.0, "spatial")
    assert avoid.object_indices == (OBJECTS.index("rock"), OBJECTS.index("rover"))


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"objects": ("boulder",)}, "objects"),
        ({"objects": ()}, "objects"),
        ({"objects": ("rock", "rock")}, "objects"),
        ({"distance": "euclidean"}, "distance"),
        ({"unit_reward": math.nan}, "unit_reward"),
        ({"unit_reward": math.inf}, "unit_reward"),
        ({"unit_reward": "big"}, "unit_reward"),
        ({"name": ""}, "name"),
    ],
)
def test_invalid_module_names_the_field(kwargs, field):
    base = {"name": "m", "objects": ("rock",), "unit_reward": 1.0, "distance": "spatial"}
    with pytest.raises(ValueError, match=field):
        Module(**{**base, **kwargs})


def test_module_is_frozen_and_hashable():
    m = default_modules()[0]
    with pytest.raises(AttributeError):
        m.unit_reward = 2.0
    assert len({m, default_modules()[0]}) == 1


def test_objects_from_a_list_become_a_tuple():
    m = Module("m", ["rock", "dump"], 1.0, "spatial")
    assert m.objects == ("rock", "dump")


@given(
    objects=st.lists(st.sampled_from(OBJECTS), min_size=1, max_size=3, unique=True),
    reward=st.floats(-10, 10, allow_nan=False),
    distance=st.sampled_from(DISTANCES),
    name=st.text(min_size=1, max_size=12),
)
def test_json_round_trip(objects, reward, distance, name):
    # A distance defined for some objects only (the path distance: the dump area) keeps those.
    objects = [o for o in objects if o in DISTANCE_OBJECTS.get(distance, OBJECTS)] or ["dump"]
    m = Module(name, tuple(objects), reward, distance)
    assert module_from_dict(json.loads(json.dumps(module_to_dict(m)))) == m


def test_from_dict_rejects_missing_and_unknown_fields():
    d = module_to_dict(default_modules()[1])
    with pytest.raises(ValueError, match="missing"):
        module_from_dict({k: v for k, v in d.items() if k != "distance"})
    with pytest.raises(ValueError, match="unknown"):
        module_from_dict({**d, "colour": "red"})


def test_a_user_module_is_just_data():
    # A third module the library has never heard of: approach the rover spatially.
    m = Module("rover_following", ("rover",), 1.0, "spatial")
    assert module_from_dict(module_to_dict(m)) == m


def test_available_modules_name_every_module_and_keep_the_papers_two():
    from excavator_jax.core.names import MODULE_NAMES
    from excavator_jax.irl.modules import available_modules

    known = available_modules()
    assert tuple(known) == MODULE_NAMES  # the names the command line's parser lists
    assert len(MODULE_NAMES) == 7
    assert all(name == m.name for name, m in known.items())
    assert tuple(known.values())[:2] == default_modules()
    # Every object has a module; progress is the dump area's temporal distance, a target.
    assert {o for m in known.values() for o in m.objects} == set(OBJECTS)
    assert known["progress"] == Module("progress", ("dump",), 1.0, "temporal")
    assert known["path_placement"] == Module("path_placement", ("dump",), 1.0, "path")


def test_modules_by_name_keeps_the_order_and_names_the_known_ones():
    from excavator_jax.irl.modules import available_modules, modules_by_name

    chosen = modules_by_name("joint_limits, obstacle_avoidance,targeted_placement")
    assert [m.name for m in chosen] == ["joint_limits", "obstacle_avoidance", "targeted_placement"]
    assert modules_by_name(["progress"]) == (available_modules()["progress"],)
    with pytest.raises(InputError, match="unknown module 'bogus'; known modules are obstacle_"):
        modules_by_name("obstacle_avoidance,bogus")
    with pytest.raises(InputError, match="twice"):
        modules_by_name("body,body")
    with pytest.raises(InputError, match="comma-separated"):
        modules_by_name("body,")
