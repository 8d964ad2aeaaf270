"""Every file the package reads goes through td3fg_jax/storage/reader.py: forged headers, zip bombs, files past
their limit, non-finite and past-float32 values are one-line refusals, before anything is allocated."""
import json
import zipfile

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from probes import small

from td3fg_jax import parser, policy, report, sweep
from td3fg_jax.config import ConfigError
from td3fg_jax.core import networks
from td3fg_jax.storage import checkpoint, reader
from td3fg_jax.training import config_file, trainer as train


def forged_npz(path, name, shape, dtype="<f4"):
    """An .npz whose member `name` declares `shape` in its .npy header but holds a few bytes."""
    header = {"descr": dtype, "fortran_order": False, "shape": shape}
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as archive, archive.open(name + ".npy", "w") as member:
        np.lib.format.write_array_header_1_0(member, header)
        member.write(b"\0" * 64)
    return str(path)


def bomb_npz(path, name):
    """A deflated member of 64 MiB of zeros and a little more: a thousandfold past its stored bytes."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive, \
            archive.open(name + ".npy", "w", force_zip64=True) as member:
        np.lib.format.write_array(member, np.zeros((2**24 + 16,), np.float32))
    return str(path)


def actor_like():
    return networks.init_actor(jax.random.PRNGKey(0), (4, 4), 3, 2)


def first_leaf_name(like):
    return jax.tree_util.keystr(jax.tree_util.tree_flatten_with_path(like)[0][0][0])


def test_an_actor_snapshot_with_a_forged_header_is_refused_before_numpy_allocates(tmp_path):
    """make_demos reads its expert snapshots with load_actor_file: a header claiming (10^12, 17)
    float32 was numpy's ArrayMemoryError ("Unable to allocate 61.8 TiB")."""
    like = actor_like()
    path = forged_npz(tmp_path / "actor.npz", first_leaf_name(like), (10**12, 17))
    with pytest.raises(checkpoint.CheckpointError, match=r"declares \(1000000000000, 17\) float32 .* but holds") as err:
        checkpoint.load_actor_file(path, like)
    assert "\n" not in str(err.value) and "Delete it and run the same command again" in str(err.value)


def test_an_actor_snapshot_zip_bomb_is_refused_before_it_inflates(tmp_path, monkeypatch):
    like = actor_like()
    path = bomb_npz(tmp_path / "actor.npz", first_leaf_name(like))
    read = []
    monkeypatch.setattr(np.lib.format, "read_array", lambda *a, **k: read.append(1))
    with pytest.raises(checkpoint.CheckpointError, match="inflation past 1000x"):
        checkpoint.load_actor_file(path, like)
    assert not read


def test_an_actor_snapshot_with_non_finite_or_past_float32_weights_is_refused(tmp_path):
    like = actor_like()
    flat = {jax.tree_util.keystr(p): np.asarray(x) for p, x in jax.tree_util.tree_flatten_with_path(like)[0]}
    name = first_leaf_name(like)
    for bad, words in ((np.nan, "NaN or infinite values"), (1e39, "past float32's range")):
        values = {**flat, name: flat[name].astype(np.float64)}
        values[name].flat[0] = bad
        path = tmp_path / f"actor_{words[:3]}.npz"
        np.savez(path, **values)
        with pytest.raises(checkpoint.CheckpointError, match=words):
            checkpoint.load_actor_file(str(path), like)
    pickled = tmp_path / "objects.npz"
    np.savez(pickled, **{**flat, name: np.array([{"a": 1}], dtype=object)})
    with pytest.raises(checkpoint.CheckpointError, match="holds Python objects"):
        checkpoint.load_actor_file(str(pickled), like)


def test_json_records_past_their_limit_are_refused_before_they_are_read(tmp_path, monkeypatch):
    config, hparams = small("total_steps=200", f"run_dir={tmp_path / 'run'}")
    train.train(config, hparams)
    monkeypatch.setattr(reader, "MAX_JSON_BYTES", 100)
    with pytest.raises(Exception, match=r"config.json: \d[\d,]* bytes, past the 100-byte limit for a run's config.json"):
        config_file.resolve(parser.parse_overrides([f"run_dir={tmp_path / 'run'}", "resume=true"]))
    with pytest.raises(report.RunUnreadable, match="past the 100-byte limit"):
        report.load_run(str(tmp_path / "run"))


def test_a_sweep_plan_past_its_limit_is_refused_as_damaged(tmp_path, monkeypatch):
    folder = tmp_path / "sweep"
    folder.mkdir()
    (folder / "sweep.json").write_text(json.dumps({"argv": [], "fixed": {}, "axes": [], "groups": [],
                                                   "pad": "x" * 200}))
    monkeypatch.setattr(reader, "MAX_JSON_BYTES", 100)
    with pytest.raises(ConfigError, match=r"sweep.json is damaged .*past the 100-byte limit for sweep.json"):
        sweep.run(["env=pointmass", "recipe=paper", "actor_hidden=8,8", "critic_hidden=8,8", "method=td3",
                   "total_steps=200", "eval_every=200", "warmup_steps=100", "buffer_size=1000", "quiet=true",
                   "actor_lr=1e-3,3e-4", f"sweep_dir={folder}", "resume=true"])


def test_a_metric_csv_past_its_limit_is_refused_by_the_report(tmp_path, monkeypatch):
    config, hparams = small("total_steps=200", f"run_dir={tmp_path / 'run'}")
    train.train(config, hparams)
    monkeypatch.setattr(reader, "MAX_CSV_BYTES", 10)
    with pytest.raises(report.RunUnreadable, match="past the 10-byte limit for a metric CSV"):
        report.load_run(str(tmp_path / "run"))


def test_a_checkpoint_declaring_more_than_the_memory_free_is_refused_before_orbax_allocates(tmp_path, monkeypatch):
    config, hparams = small("total_steps=200", f"run_dir={tmp_path / 'run'}")
    trainer, _ = train.train(config, hparams)
    assert policy.load(str(tmp_path / "run"))(jnp.zeros(4)).shape == (2,)
    monkeypatch.setattr(reader, "available_memory", lambda: 1000)
    with pytest.raises(checkpoint.CheckpointError, match=r"is refused: .*past the 1,000 bytes of memory free") as err:
        policy.load(str(tmp_path / "run"))
    assert "\n" not in str(err.value)
