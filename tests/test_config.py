import os

import pytest

from td3fg_jax import config as C, demos as demo_io
from td3fg_jax.config import ConfigError


def test_unknown_key_suggests_nearest():
    with pytest.raises(C.ConfigError, match="Did you mean: seeds"):
        C.parse_overrides(["sedes=8"])


def test_bad_values_are_refused_with_choices():
    with pytest.raises(C.ConfigError, match="Did you mean: td3fg"):
        C.resolve(C.parse_overrides(["method=td3gf"]))
    with pytest.raises(C.ConfigError, match="choose one of"):
        C.parse_overrides(["env=humanoidd"])
    with pytest.raises(C.ConfigError, match="whole number"):
        C.parse_overrides(["seeds=2.5"])
    with pytest.raises(C.ConfigError, match="true or false"):
        C.parse_overrides(["generator_noise=maybe"])
    with pytest.raises(C.ConfigError, match="key=value"):
        C.parse_overrides(["ant"])


def test_typed_values():
    overrides = C.parse_overrides(["T2=3e5", "total_steps=1e6", "actor_hidden=64-64", "generator_noise=true"])
    assert overrides == {"T2": 3e5, "total_steps": 1_000_000, "actor_hidden": (64, 64), "generator_noise": True}


def test_presets_set_switches_and_explicit_switches_win():
    config, _ = C.resolve(C.parse_overrides(["method=td3fg_noise"]))
    assert (config.bc_loss, config.generator_noise, config.demos_in_replay) == ("decay", True, False)
    config, _ = C.resolve(C.parse_overrides(["generator_noise=false", "method=td3fg_noise"]))
    assert config.generator_noise is False and config.bc_loss == "decay"
    config, _ = C.resolve(C.parse_overrides(["method=ddpgfd"]))
    assert config.demos_in_replay and config.replay_demo_select == "best" and config.replay_demo_transitions == 10_000
    config, _ = C.resolve(C.parse_overrides(["method=bc_finetune"]))
    assert config.actor_init == "generator" and config.uses_generator
    assert not C.resolve(C.parse_overrides(["method=td3"]))[0].uses_demos


def test_invalid_combinations_are_explained():
    # both keys given: nothing is derived (tests/test_first_hour.py covers a derived eval_every)
    with pytest.raises(C.ConfigError, match="multiple of eval_every=1000"):
        C.resolve(C.parse_overrides(["total_steps=1234", "eval_every=1000"]))


def test_help_lists_every_key():
    text = C.help_text()
    for key in C.ALL_KEYS:
        assert f"  {key} " in text
    for method in C.PRESETS:
        assert method in text


def test_help_says_what_the_default_recipe_sets_on_each_env():
    """The listed key=value pairs are the default recipe's: given by hand with recipe=paper, they
    resolve to what the default gives (the values the help table shows are the paper recipe's)."""
    lines = C.help_text().splitlines()
    start = next(i for i, line in enumerate(lines) if "The default recipe, fast, sets:" in line)
    common = lines[start + 1].split(" (T1")[0].split()
    for env in ("halfcheetah", "walker2d", "ant"):
        own = next((line.split(": ", 1)[1].split() for line in lines[start + 2:start + 4]
                    if line.startswith(f"  and on {env}: ")), [])
        by_hand = C.resolve(C.parse_overrides(["recipe=paper", f"env={env}", *common, *own,
                                               "T2=40000", "T3=40000", *(["T1=80000"] if not own else [])],
                                              later_wins=True))
        default = C.resolve(C.parse_overrides([f"env={env}"]))
        assert by_hand[1] == default[1]
        assert C.flat_settings(by_hand[0]) == {**C.flat_settings(default[0]), "recipe": "paper"}


def test_json_round_trip():
    config, hparams = C.resolve(C.parse_overrides(["method=qfilter", "T1=123"]))
    assert C.from_json(C.to_json(config, hparams)) == (config, hparams)


def test_run_options_are_their_own_section_and_older_flat_files_still_load():
    config, hparams = C.resolve(C.parse_overrides(["method=td3fg", "total_steps=20000", "run_dir=runs/x",
                                                   "checkpoint_every=10000"]))
    blob = C.to_json(config, hparams)
    assert "total_steps" not in blob["config"] and blob["run"]["total_steps"] == 20000
    assert "total_steps" not in C.program_settings(config)  # what the program cache keys on
    older = {"config": {**blob["config"], **blob["run"]}, "hparams": blob["hparams"]}  # before RunOptions
    assert C.from_json(older) == (config, hparams)


def test_a_resume_may_change_run_options_but_no_program_setting():
    stored = C.resolve(C.parse_overrides(["method=td3", "total_steps=20000", "checkpoint_every=10000"]))
    config, _ = C.resolve(C.parse_overrides(["resume=true", "run_dir=r", "total_steps=40000",
                                             "checkpoint_every=20000", "quiet=true"]), stored)
    assert (config.run.total_steps, config.run.checkpoint_every, config.run.quiet) == (40000, 20000, True)
    assert C.program_settings(config) == C.program_settings(stored[0])
    with pytest.raises(C.ConfigError, match="batch_size: stored 256, given 64"):
        C.resolve(C.parse_overrides(["resume=true", "run_dir=r", "batch_size=64"]), stored)


def test_method_auto_picks_td3fg_only_when_demos_exist(tmp_path):
    assert C.resolve(C.parse_overrides(["env=pointmass"]))[0].method == "td3"
    assert C.resolve(C.parse_overrides(["env=pointmass", f"demos={tmp_path / 'd.npz'}"]))[0].method == "td3fg"
    for env in ("ant", "walker2d", "halfcheetah"):
        expected = "td3fg" if os.path.isfile(demo_io.shipped_path(env)) else "td3"
        config, _ = C.resolve(C.parse_overrides([f"env={env}"]))
        assert config.method == expected and config.bc_loss == ("decay" if expected == "td3fg" else "none")


@pytest.mark.parametrize("argv, message", [
    (["num_envs=0"], "num_envs must be positive"),
    (["actor_hidden=-16"], "expected positive layer sizes"),
    (["critic_hidden=64,,64"], "expected positive layer sizes"),
    (["batch_size=512", "buffer_size=100"], "batch_size=512 is larger than buffer_size=100"),
    (["buffer_size=1"], "larger than buffer_size=1"),
    (["warmup_steps=20000", "total_steps=10000", "eval_every=5000", "checkpoint_every=5000"],
     "warmup_steps=20000 is more than total_steps=10000"),
    (["actor_lr=-1e-4"], "actor_lr must be >= 0"),
    (["critic_lr=-1"], "critic_lr must be >= 0"),
    (["ou_dt=0"], "ou_dt must be positive"),
    (["seeds=1e30"], "at most 2,147,483,647"), (["seeds=200000"], "more than 100,000 runs"),
    (["seeds=2", "seeds=3"], "seeds is given twice"),
    (["seeds="], "seeds= needs a value"),
])
def test_bad_values_are_refused_with_the_reason(argv, message):
    with pytest.raises(ConfigError, match=message):
        C.resolve(C.parse_overrides(argv))


def test_a_bad_value_names_the_kind_expected_and_a_default_only_where_there_is_one():
    """A recipe sets actor_lr and the network sizes per recipe and env, so the error gives the paper
    recipe's value and points to `run help`, never "default is 0.0001" when the default run uses 3e-4;
    a key no recipe sets has one default. Numbers are asked for as numbers, whatever float() says."""
    messages = {}
    for arg in ("seeds=x", "actor_lr=abc", "actor_hidden=0,4", "quiet=maybe", "actor_lr="):
        with pytest.raises(ConfigError) as caught:
            C.parse_overrides([arg])
        messages[arg] = str(caught.value)
    assert messages["seeds=x"].endswith("expected a whole number, like 1000 (default is 1)")
    assert "expected a number, like 3e-4 (0.0001 in recipe=paper; `run help` lists the default recipe's)" in messages["actor_lr=abc"]
    assert "(256,512,256 in recipe=paper; `run help`" in messages["actor_hidden=0,4"]
    assert messages["quiet=maybe"].endswith("(default is false)")
    assert "(0.0001 in recipe=paper" in messages["actor_lr="]
    assert not any("float" in m for m in messages.values())


def test_spaces_around_a_value_never_matter():
    """The documented rule: a value is read without the spaces around it, for every kind of key."""
    spaced = C.resolve(C.parse_overrides(["env= halfcheetah", "seeds= 3 ", "T1= 1e5", "generator_noise= true",
                                          "actor_hidden= 64,64"]))
    plain = C.resolve(C.parse_overrides(["env=halfcheetah", "seeds=3", "T1=1e5", "generator_noise=true",
                                         "actor_hidden=64,64"]))
    assert spaced == plain


def test_a_run_from_before_ou_dt_keeps_its_dt_of_one():
    config, hparams = C.resolve({})
    blob = C.to_json(config, hparams)
    del blob["hparams"]["ou_dt"]
    assert C.from_json(blob)[1].ou_dt == 1.0
