import json

import jax
import numpy as np
import pytest

from excavator_jax.agents.policy import random_policy
from excavator_jax.runs import demos as demos_lib
from excavator_jax.runs import registry


@pytest.fixture(scope="module")
def recorded(env, scenarios):
    return demos_lib.collect_demos(random_policy(), scenarios[:4], 7, env=env, progress=False)


def _leaves(d):
    return jax.tree.leaves((d.scenarios, [getattr(d, k) for k in demos_lib._ARRAYS]))


def test_collect_records_valid_episodes(env, recorded):
    e, t = recorded.actions.shape
    assert e == 4 and t == env.config.max_decisions
    assert np.all(recorded.lengths >= 1) and np.all(recorded.lengths <= t)
    valid = recorded.valid
    chosen = np.take_along_axis(recorded.masks, recorded.actions[..., None], -1)[..., 0]
    assert np.all(chosen[valid])  # every recorded action was allowed
    assert recorded.meta["demonstrator"] == "random" and recorded.meta["seed"] == 7
    assert recorded.meta["dynamics"] == "servo"  # the machine, recorded
    demos_lib.validate_demos(recorded)


def test_same_seed_same_demos_across_chunk_sizes(env, scenarios, recorded):
    again = demos_lib.collect_demos(
        random_policy(), scenarios[:4], 7, env=env, chunk_size=3, progress=False
    )
    # Decisions are identical; XLA may vectorise float arithmetic differently per batch size, so
    # continuous states agree to float precision.
    for name in ("actions", "masks", "lengths", "success", "collided"):
        np.testing.assert_array_equal(getattr(recorded, name), getattr(again, name))
    for name in ("qpos", "obs", "path_length"):
        np.testing.assert_allclose(getattr(recorded, name), getattr(again, name), atol=1e-5)


def test_save_load_round_trip_exactly(tmp_path, recorded):
    path = str(tmp_path / "d.npz")
    demos_lib.save_demos(path, recorded)
    loaded = demos_lib.load_demos(path)
    for a, b in zip(_leaves(recorded), _leaves(loaded)):
        np.testing.assert_array_equal(a, b)
        assert np.asarray(a).dtype == np.asarray(b).dtype
    assert loaded.meta == recorded.meta


def _rewrite(tmp_path, recorded, **changes):
    path = str(tmp_path / "bad.npz")
    demos_lib.save_demos(path, recorded)
    with np.load(path) as data:
        arrays = dict(data)
    arrays.update(changes)
    for key in [k for k, v in changes.items() if v is None]:
        del arrays[key]
    np.savez(path, **arrays)
    return path


def test_bad_files_get_clear_errors(tmp_path, recorded):
    actions = recorded.actions.copy()
    ep, ts = 1, 0
    forbidden = (
        int(np.flatnonzero(~recorded.masks[ep, ts])[0])
        if not recorded.masks[ep, ts].all()
        else None
    )
    if forbidden is not None:
        actions[ep, ts] = forbidden
        with pytest.raises(ValueError, match="episode 1, timestep 0 was not allowed"):
            demos_lib.load_demos(_rewrite(tmp_path, recorded, actions=actions))
    actions = recorded.actions.copy()
    actions[2, 0] = 9
    with pytest.raises(ValueError, match="actions: 9 at episode 2, timestep 0 outside 0..6"):
        demos_lib.load_demos(_rewrite(tmp_path, recorded, actions=actions))
    qpos = recorded.qpos.copy()
    qpos[0, 0, 1] = np.nan
    with pytest.raises(ValueError, match="qpos: NaN or inf at episode 0, timestep 0"):
        demos_lib.load_demos(_rewrite(tmp_path, recorded, qpos=qpos))
    with pytest.raises(ValueError, match="masks: expected shape"):
        demos_lib.load_demos(_rewrite(tmp_path, recorded, masks=recorded.masks[:, :, :3]))
    with pytest.raises(ValueError, match="masks: expected dtype bool"):
        demos_lib.load_demos(_rewrite(tmp_path, recorded, masks=recorded.masks.astype(np.float32)))
    with pytest.raises(ValueError, match="missing key.*lengths"):
        demos_lib.load_demos(_rewrite(tmp_path, recorded, lengths=None))
    meta = json.dumps(dict(recorded.meta, format_version=99))
    with pytest.raises(ValueError, match="format_version 99"):
        demos_lib.load_demos(_rewrite(tmp_path, recorded, meta_json=np.asarray(meta)))
    truncated = tmp_path / "truncated.npz"
    demos_lib.save_demos(str(truncated), recorded)
    truncated.write_bytes(truncated.read_bytes()[:200])
    with pytest.raises(ValueError, match="cannot read"):
        demos_lib.load_demos(str(truncated))


def test_policy_specs(env, tmp_path):
    assert registry.policy_from_spec("random", env).name == "random"
    fit = tmp_path / "theta.json"
    fit.write_text(json.dumps({"params": {"r": [0.3, 0.7], "gamma": [0.5, 0.9], "eta": 0.1}}))
    assert registry.policy_from_spec(f"irl:{fit}", env).name == "irl"
    for bad, message in [
        ("nonsense", "unknown spec"),
        ("irl:", "unknown spec"),
        (f"irl:{tmp_path / 'absent.json'}", "no such file"),
        (f"bc:{tmp_path / 'absent'}", "no such checkpoint"),
    ]:
        with pytest.raises(ValueError, match=message):
            registry.policy_from_spec(bad, env)
    (tmp_path / "junk.json").write_text("{not json")
    with pytest.raises(ValueError, match="cannot read"):
        registry.policy_from_spec(f"irl:{tmp_path / 'junk.json'}", env)
