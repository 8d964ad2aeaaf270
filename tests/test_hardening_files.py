"""Files in a run folder are untrusted: a checkpoint from another run, a config.json with a key
deleted or a value of the wrong type, planted symbolic links, and a start that fails after its
checks leave nothing behind."""
import json
import os
import shutil

import pytest
from probes import small

from td3fg_jax import config as C, parser, policy
from td3fg_jax.storage import checkpoint, layout, reader
from td3fg_jax.training import config_file, run_folder, trainer as train


def test_a_checkpoint_copied_from_another_seed_is_refused(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for folder, seed in ((a, 0), (b, 1)):
        config, hparams = small(f"run_dir={folder}", f"seed={seed}", "total_steps=400", "checkpoint_every=200")
        train.train(config, hparams)
    shutil.rmtree(b / "checkpoints")
    shutil.copytree(a / "checkpoints", b / "checkpoints")
    config, hparams = small(f"run_dir={b}", "resume=true", "total_steps=600")
    with pytest.raises(checkpoint.CheckpointError, match="written by another run .seed: checkpoint 0, run 1"):
        train.train(config, hparams)


@pytest.fixture
def finished_run(tmp_path):
    folder = tmp_path / "run"
    config, hparams = small(f"run_dir={folder}", "total_steps=200", "checkpoint_every=200", "batch_size=32")
    train.train(config, hparams)
    return folder


def edit_config(folder, edit):
    blob = json.loads((folder / "config.json").read_text())
    edit(blob)
    (folder / "config.json").write_text(json.dumps(blob))


@pytest.mark.parametrize("edit, message", [
    (lambda b: b["config"].pop("batch_size"), "lacks batch_size"),
    (lambda b: b["hparams"].__setitem__("actor_lr", float("nan")), "actor_lr='nan': expected a finite number"),
    (lambda b: b["config"].__setitem__("batch_size", "32"), "batch_size='32', where a whole number belongs"),
    (lambda b: b["config"].__setitem__("actor_hidden", [16, None]), "actor_hidden=.16, None., where a list of whole numbers belongs"),
    (lambda b: b["config"].__setitem__("seeds", True), "seeds=True, where a whole number belongs"),
    (lambda b: b.__setitem__("config", [1, 2]), "no 'config' and 'hparams' sections"),
])
def test_an_edited_or_damaged_stored_config_is_refused_with_the_file_and_the_key(finished_run, edit, message):
    edit_config(finished_run, edit)
    before = (finished_run / "config.json").read_text()
    with pytest.raises(C.ConfigError, match=message) as err:
        config_file.resolve(parser.parse_overrides([f"run_dir={finished_run}", "resume=true", "total_steps=400"]))
    assert "config.json" in str(err.value)
    with pytest.raises(C.ConfigError, match=message) as err:
        policy.run_config(str(finished_run))  # what load_policy and render read
    assert "config.json" in str(err.value)
    assert (finished_run / "config.json").read_text() == before  # nothing rewritten


def test_a_stored_value_the_checks_refuse_is_blamed_on_the_file_and_a_given_one_on_the_command(finished_run):
    """seeds=-1 in config.json has the right type, so only the config's checks catch it: the error
    names the file (the user typed no seeds=). A bad key on the command line is not blamed on it."""
    edit_config(finished_run, lambda b: b["config"].__setitem__("seeds", -1))
    with pytest.raises(C.ConfigError, match="(?s)config.json holds settings this version refuses.*seeds must be positive"):
        config_file.resolve(parser.parse_overrides([f"run_dir={finished_run}", "resume=true", "total_steps=400"]))
    edit_config(finished_run, lambda b: b["config"].__setitem__("seeds", 1))
    with pytest.raises(C.ConfigError, match="total_steps must be positive") as err:
        config_file.resolve(parser.parse_overrides([f"run_dir={finished_run}", "resume=true", "total_steps=-3"]))
    assert "config.json" not in str(err.value)


def test_a_config_json_that_is_not_json_is_named_once_by_resume_and_by_load_policy(finished_run):
    (finished_run / "config.json").write_text("{")
    path = str(finished_run / "config.json")
    for read, says in ((lambda: config_file.resolve(parser.parse_overrides([f"run_dir={finished_run}", "resume=true"])),
                        "cannot resume"),
                       (lambda: policy.run_config(str(finished_run)), "damaged or not a run's")):
        with pytest.raises(C.ConfigError, match=r"is unreadable \(not JSON: Expecting property name") as err:
            read()
        assert str(err.value).count(path) == 1 and says in str(err.value)
    assert (finished_run / "config.json").read_text() == "{"


def test_a_config_json_that_is_a_folder_is_one_line_for_resume_not_a_traceback(tmp_path):
    (tmp_path / "run" / "config.json").mkdir(parents=True)
    with pytest.raises(C.ConfigError, match="config.json is unreadable .*Is a directory.*cannot resume"):
        config_file.resolve(parser.parse_overrides([f"run_dir={tmp_path / 'run'}", "resume=true"]))


def test_symbolic_links_in_a_run_folder_are_refused_and_never_written_through(finished_run, tmp_path):
    target = tmp_path / "precious.txt"
    target.write_text("keep me")
    os.remove(finished_run / "log.txt")
    os.symlink(target, finished_run / "log.txt")
    config, hparams = small(f"run_dir={finished_run}", "resume=true", "total_steps=400")
    with pytest.raises(run_folder.RunFolderError, match="symbolic links where a run keeps plain files .log.txt"):
        train.train(config, hparams)
    assert target.read_text() == "keep me"


def test_a_planted_lock_link_is_not_followed(tmp_path):
    target = tmp_path / "precious.txt"
    target.write_text("keep me")
    folder = tmp_path / "run"
    folder.mkdir()
    os.symlink(target, folder / layout.LOCK)
    with pytest.raises(run_folder.RunFolderError, match="symbolic link"):
        with run_folder.FolderLock(str(folder)):
            pass
    assert target.read_text() == "keep me"


def test_bc_finetune_with_mismatched_sizes_is_refused_before_any_folder_exists(tmp_path):
    with pytest.raises(C.ConfigError, match="actor_hidden must equal generator_hidden"):
        small(f"run_dir={tmp_path / 'run'}", "method=bc_finetune", "actor_hidden=16,16", "generator_hidden=32,32")
    assert not (tmp_path / "run").exists()


SWEEP = ["env=pointmass", "actor_hidden=16,16", "critic_hidden=16,16", "batch_size=32", "episode_length=50",
         "eval_every=200", "total_steps=200", "checkpoint_every=200", "warmup_steps=100", "eval_episodes=2",
         "buffer_size=1000", "quiet=true", "method=td3"]


def test_a_sweep_refuses_a_folder_that_holds_a_run(finished_run):
    from td3fg_jax import sweep

    before = (finished_run / "config.json").read_text()
    with pytest.raises(C.ConfigError, match="is a run folder and holds no sweep.json"):
        sweep.run([*SWEEP, "T1=300,900", f"sweep_dir={finished_run}"])
    assert (finished_run / "config.json").read_text() == before


@pytest.mark.heavy
def test_run_resume_on_a_sweep_combination_says_to_resume_the_sweep(tmp_path):
    from td3fg_jax import sweep

    folder = tmp_path / "sweep"
    sweep.run([*SWEEP, "T1=300,900", f"sweep_dir={folder}"])
    combination = next(p for p in folder.iterdir() if p.name.startswith("T1"))
    csv = (combination / "metrics" / "seed_0.csv").read_text()
    config, hparams = config_file.resolve(parser.parse_overrides([f"run_dir={combination}", "resume=true", "total_steps=400"]))
    with pytest.raises(run_folder.RunFolderError, match="is a combination of the sweep.*td3fg_jax.sweep"):
        train.train(config, hparams)
    assert (combination / "metrics" / "seed_0.csv").read_text() == csv


def demo_file(tmp_path, name="d.npz", metadata=None, **changes):
    """A valid small dataset (two episodes of 10) written as .npz, with some arrays replaced."""
    import numpy as np

    obs = np.random.default_rng(0).normal(size=(20, 4))
    arrays = dict(observations=obs, actions=np.zeros((20, 2)), rewards=np.ones(20), next_observations=obs,
                  terminals=np.zeros(20, bool), timeouts=np.zeros(20, bool), episode_starts=np.array([0, 10]),
                  episode_lengths=np.array([10, 10]), episode_returns=np.array([10.0, 10.0]))
    arrays.update(changes)
    path = tmp_path / name
    np.savez(path, **arrays, metadata=metadata if metadata is not None else json.dumps({"env": "pointmass"}))
    return str(path)


def test_demo_values_are_validated_at_the_trainers_precision_and_type(tmp_path):
    import numpy as np

    from td3fg_jax.data import demos as demo_io

    demo_io.load(demo_file(tmp_path))  # the planted file is valid as written
    big = np.full((20, 4), 1e39)  # finite in float64, inf in float32
    cases = [(dict(observations=big, next_observations=big), "past float32's range"),
             (dict(rewards=np.array(["1.0"] * 20)), "rewards has dtype"),
             (dict(terminals=np.array(["no"] * 20)), "terminals has dtype"),
             (dict(terminals=np.full(20, 0.5)), r"terminals holds values other than 0 and 1 \(0.5\)"),
             (dict(timeouts=np.arange(20) % 3), r"timeouts holds values other than 0 and 1 \(2\)"),
             (dict(metadata=json.dumps([1, 2])), "metadata is a list")]
    for index, (changes, message) in enumerate(cases):
        with pytest.raises(demo_io.DemoError, match=message):
            demo_io.load(demo_file(tmp_path, f"bad{index}.npz", **changes))


def test_a_demo_header_that_declares_more_than_the_file_or_the_limit_is_refused_unread(tmp_path):
    import io
    import zipfile

    import numpy as np

    from td3fg_jax.data import demos as demo_io

    def forged(name, shape, compress):
        header = io.BytesIO()
        np.lib.format.write_array_header_2_0(header, {"descr": "<f4", "fortran_order": False, "shape": shape})
        path = tmp_path / name
        with zipfile.ZipFile(path, "w", compression=compress) as archive:
            archive.writestr("observations.npy", b"\x93NUMPY\x02\x00" + header.getvalue()[8:] + b"\0" * 64)
        return str(path)

    with pytest.raises(demo_io.DemoError, match="declares .* but holds"):
        demo_io.load(forged("stored.npz", (10**6, 17), zipfile.ZIP_STORED))
    with pytest.raises(demo_io.DemoError, match="past the .*-byte limit"):
        demo_io.load(forged("deflated.npz", (10**12, 17), zipfile.ZIP_DEFLATED))


def test_bombs_and_files_larger_than_free_memory_are_refused_before_reading(tmp_path, monkeypatch):
    """Under the size limit but still hostile: a deflated .npz member of zeros (100 MB from about
    100 kB), an HDF5 dataset declared but never written (compressed chunks, nothing stored), and a
    dataset larger than the memory free; each is one DemoError before any array is read."""
    import zipfile

    import h5py
    import numpy as np

    from td3fg_jax.data import demos as demo_io

    bomb = tmp_path / "bomb.npz"
    zeros = np.zeros((25 * 2**20,), np.float32)  # 100 MiB
    with zipfile.ZipFile(bomb, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        with archive.open("observations.npy", "w", force_zip64=True) as member:
            np.lib.format.write_array(member, zeros)
    assert bomb.stat().st_size < 2**20
    read = []
    monkeypatch.setattr(np.lib.format, "read_array", lambda *a, **k: read.append(1))
    with pytest.raises(demo_io.DemoError, match="inflation past 1000x"):
        demo_io.load(str(bomb))
    empty = tmp_path / "bomb.hdf5"
    with h5py.File(empty, "w") as f:
        for name in ("observations", "next_observations"):
            f.create_dataset(name, shape=(2**22, 17), dtype="f4", compression="gzip", chunks=(2**16, 17))
    with pytest.raises(demo_io.DemoError, match="dataset .*observations .* inflation past 1000x"):
        demo_io.load(str(empty))
    monkeypatch.setattr(reader, "available_memory", lambda: 100)
    with pytest.raises(demo_io.DemoError, match="past the 100 bytes of memory free"):
        demo_io.load(demo_file(tmp_path))
    assert not read


def test_a_damaged_saved_generator_is_set_aside_and_taken_from_the_checkpoint(tmp_path, pointmass_demos):
    import numpy as np

    folder = tmp_path / "run"
    common = ["method=td3fg", f"demos={pointmass_demos}", "checkpoint_every=200"]
    config, hparams = small(f"run_dir={folder}", "total_steps=200", *common)
    trainer, _ = train.train(config, hparams)
    original = [np.asarray(x) for x in __import__("jax").tree.leaves(trainer.state.generator)]
    for data in (p for p in (folder / "generator").rglob("*") if p.is_file() and p.parent.name == "d"):
        blob = bytearray(data.read_bytes())
        blob[len(blob) // 2:len(blob) // 2 + 32] = bytes(32)  # zero a run of bytes in every array file
        data.write_bytes(bytes(blob))
    config, hparams = small(f"run_dir={folder}", "resume=true", "total_steps=400", *common)
    resumed, _ = train.train(config, hparams)
    restored = [np.asarray(x) for x in __import__("jax").tree.leaves(resumed.state.generator)]
    assert all(np.array_equal(a, b) for a, b in zip(original, restored))
    assert any(p.name.startswith("generator.damaged-") for p in folder.iterdir())
