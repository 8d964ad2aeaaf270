"""The stored-program cache: same results as the plain jitted chunk, no tracing on a hit, a fresh
key when the program changes, and a damaged file replaced rather than trusted."""
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from probes import same, small, straight_and_resumed

from td3fg_jax.core import program
from td3fg_jax.storage import program_cache
from td3fg_jax.training import resources, trainer as train


@pytest.fixture
def program_dir(tmp_path, monkeypatch):
    folder = tmp_path / "programs"
    monkeypatch.setenv("TD3FG_JAX_PROGRAM_CACHE", str(folder))
    return folder


def run(config, hparams, chunks=2, cached=False, log=print):
    trainer = train.Trainer.build(config, hparams, log=log)
    if cached:
        assert trainer.use_program_cache(log)
    for i in range(chunks):
        metrics = trainer.run_chunk(i)
    return trainer, metrics, trainer.eval_returns(0)


def test_stored_program_equals_plain_chunk_and_skips_tracing(program_dir):
    config, hparams = small("seeds=2", "warmup_steps=100")
    plain, plain_metrics, plain_eval = run(config, hparams)

    first, metrics, returns = run(config, hparams, cached=True)
    assert first.chunk.last_source == "exported" and first.evaluate.last_source == "exported"
    assert len(list(program_dir.glob("chunk-*.jaxexport"))) == 1
    assert same(first.state, plain.state) and same(metrics, plain_metrics) and np.array_equal(returns, plain_eval)

    before = dict(program.TRACE_COUNTS)
    second, metrics, returns = run(config, hparams, cached=True)
    assert second.chunk.last_source == "disk" and second.evaluate.last_source == "disk"
    assert program.TRACE_COUNTS["chunk"] == before["chunk"] and program.TRACE_COUNTS["evaluate"] == before["evaluate"]
    assert same(second.state, plain.state) and np.array_equal(returns, plain_eval)


def test_key_changes_with_config_and_with_argument_shapes(program_dir):
    config, hparams = small()
    trainer = train.Trainer.build(config, hparams)
    trainer.use_program_cache()
    trainer.run_chunk(0)
    key = trainer.chunk.last_key
    other, hp = small("batch_size=16")
    other_trainer = train.Trainer.build(other, hp)
    other_trainer.use_program_cache()
    other_trainer.run_chunk(0)
    assert other_trainer.chunk.last_key != key
    wider, hp = small("seeds=3")  # same config fields that matter but for seeds: different leaf shapes
    leaves_now, trees = program_cache.signature((trainer.state, jnp.asarray(0, jnp.int32)))
    wider_state = train.Trainer.build(wider, hp).state
    leaves_wide, trees_wide = program_cache.signature((wider_state, jnp.asarray(0, jnp.int32)))
    identity = trainer.chunk.identity
    assert (program_cache.program_key("chunk", identity, leaves_now, trees)
            != program_cache.program_key("chunk", identity, leaves_wide, trees_wide))


def test_damaged_program_file_is_exported_again(program_dir):
    config, hparams = small()
    reference, _, _ = run(config, hparams, chunks=1, cached=True)
    (path,) = program_dir.glob("chunk-*.jaxexport")
    path.write_bytes(path.read_bytes()[:100])  # truncated
    messages = []
    trainer, _, _ = run(config, hparams, chunks=1, cached=True, log=messages.append)
    assert any("unreadable stored program" in m and str(path) in m for m in messages)
    assert trainer.chunk.last_source == "exported" and same(trainer.state, reference.state)
    again, _, _ = run(config, hparams, chunks=1, cached=True)
    assert again.chunk.last_source == "disk"


def test_cli_runs_use_the_cache_and_a_second_run_repeats_the_first(program_dir, tmp_path):
    config, hparams = small("total_steps=400", "checkpoint_every=200", f"run_dir={tmp_path / 'a'}")
    first, history = train.train(config, hparams)
    assert isinstance(first.chunk, program_cache.ExportedProgram)
    before = program.TRACE_COUNTS["chunk"]
    config, hparams = small("total_steps=400", "checkpoint_every=200", f"run_dir={tmp_path / 'b'}")
    second, history_b = train.train(config, hparams)
    assert program.TRACE_COUNTS["chunk"] == before and second.chunk.last_source == "disk"
    assert same(first.state, second.state)


def test_off_switch(monkeypatch):
    monkeypatch.setenv("TD3FG_JAX_PROGRAM_CACHE", "off")
    config, hparams = small()
    trainer = train.Trainer.build(config, hparams)
    assert not trainer.use_program_cache() and not isinstance(trainer.chunk, program_cache.ExportedProgram)


def test_unstorable_program_falls_back_to_the_plain_chunk(program_dir, monkeypatch):
    config, hparams = small()
    plain, _, _ = run(config, hparams, chunks=1)

    def no_flatbuffers(self, *a, **k):
        raise ImportError("Please install 'flatbuffers' in order to use Exported serialization")

    monkeypatch.setattr(jax.export.Exported, "serialize", no_flatbuffers)
    messages = []
    trainer, _, _ = run(config, hparams, chunks=1, cached=True, log=messages.append)
    assert trainer.chunk.failed and any("without the stored-program cache" in m for m in messages)
    assert same(trainer.state, plain.state) and not list(program_dir.glob("*.jaxexport"))


class _Wrapped:  # like MJX's hashable numpy wrapper: its repr is an address
    def __init__(self, array):
        self.array = array


class _Node:
    def __init__(self, leaf, aux):
        self.leaf, self.aux = leaf, aux


jax.tree_util.register_pytree_node(_Node, lambda n: ((n.leaf,), n.aux), lambda aux, children: _Node(children[0], aux))


def test_tree_description_is_stable_and_sees_array_metadata():
    describe = lambda aux: program_cache.describe_tree(jax.tree.structure(_Node(1.0, aux)))  # noqa: E731
    assert describe((_Wrapped(np.arange(3)), object())) == describe((_Wrapped(np.arange(3)), object()))
    assert describe((_Wrapped(np.arange(3)),)) != describe((_Wrapped(np.arange(4)),))
    assert describe((_Wrapped(np.arange(3)),)) != describe((_Wrapped(np.arange(3) + 1),))


def test_prune_keeps_the_most_recently_used(tmp_path):
    for i in range(5):
        path = tmp_path / f"chunk-{i}.jaxexport"
        path.write_bytes(b"x")
        os.utime(path, (1000 + i, 1000 + i))
    (tmp_path / "other.txt").write_text("kept")
    program_cache.prune(str(tmp_path), keep=2)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["chunk-3.jaxexport", "chunk-4.jaxexport", "other.txt"]


def test_resume_through_the_cache_equals_an_uninterrupted_run(program_dir, tmp_path):
    """A restored state has the same signature as a fresh one (so it finds the stored program),
    and resuming through stored programs reproduces the straight run bitwise."""
    common = ["seeds=2", "total_steps=800", "checkpoint_every=400"]
    straight, rows, resumed, resumed_rows = straight_and_resumed(tmp_path, *common)
    assert resumed.chunk.last_source == "disk" and resumed.chunk.last_key == straight.chunk.last_key
    assert same(straight.state, resumed.state)
    np.testing.assert_array_equal([r["eval_return"] for r in rows], [r["eval_return"] for r in resumed_rows])


def test_the_xla_cache_takes_jaxs_own_minimum_compile_time_where_set(monkeypatch):
    """The package caches programs that took 0.5 s or more to compile; JAX's own variable, where set,
    wins (the suite sets 0 in conftest.py, so a second run loads its many small programs)."""
    folder, minimum = jax.config.jax_compilation_cache_dir, jax.config.jax_persistent_cache_min_compile_time_secs
    try:
        monkeypatch.delenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", raising=False)
        resources.enable_compilation_cache(folder)
        assert jax.config.jax_persistent_cache_min_compile_time_secs == 0.5
        monkeypatch.setenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "2")
        resources.enable_compilation_cache(folder)
        assert jax.config.jax_persistent_cache_min_compile_time_secs == 2.0
    finally:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", minimum)


def test_the_code_digest_reads_every_subpackage_so_any_code_change_invalidates_stored_programs():
    sources = {os.path.relpath(path, program_cache.PACKAGE_ROOT) for path in program_cache.package_sources()}
    for module in ("core/losses.py", "core/agent.py", "core/program.py", "training/trainer.py", "config.py"):
        assert module.replace("/", os.sep) in sources
