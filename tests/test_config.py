import dataclasses
import json
import os
import re

import pytest

import td3fg_jax
from td3fg_jax import config as C, parser
from td3fg_jax.config import ConfigError
from td3fg_jax.data import demos as demo_io
from td3fg_jax.training import config_file


def test_unknown_key_suggests_nearest():
    with pytest.raises(C.ConfigError, match="Did you mean: seeds"):
        parser.parse_overrides(["sedes=8"])


def test_names_from_the_paper_and_other_td3_code_point_to_the_keys_that_do_the_job():
    """The paper's gamma is its BC decay, not the discount, and sfujim/TD3's or SB3's names are not
    close in spelling to ours: each gets a hint naming keys that exist."""
    for name, keys in (("gamma", ("discount", "T3")), ("alpha", ("T1", "init_temperature")), ("polyak", ("tau",)),
                       ("policy_freq", ("policy_delay",)), ("policy_noise", ("target_noise",)),
                       ("expl_noise", ("ou_sigma",)), ("start_timesteps", ("warmup_steps",)),
                       ("total_timesteps", ("total_steps",)), ("lr", ("actor_lr", "critic_lr"))):
        with pytest.raises(C.ConfigError, match=f"unknown config key '{name}'") as raised:
            parser.parse_overrides([f"{name}=1"])
        assert all(key in C.ALL_KEYS and key in str(raised.value) for key in keys), str(raised.value)
    for name, hint in parser.KEY_HINTS.items():  # every key a hint names in backquotes is a real key
        for key in re.findall(r"`([a-z_0-9]+)`", hint):
            assert key in C.ALL_KEYS, (name, key)
    with pytest.raises(C.ConfigError) as raised:  # a command line without those keys gets no hint naming them
        parser.parse_overrides(["alpha=1"], {"seed": C.ALL_KEYS["seed"]})
    assert "init_temperature" not in str(raised.value)


def test_bad_values_are_refused_with_choices():
    with pytest.raises(C.ConfigError, match="Did you mean: td3fg"):
        parser.resolve(parser.parse_overrides(["method=td3gf"]))
    with pytest.raises(C.ConfigError, match="choose one of"):
        parser.parse_overrides(["env=humanoidd"])
    with pytest.raises(C.ConfigError, match="whole number"):
        parser.parse_overrides(["seeds=2.5"])
    with pytest.raises(C.ConfigError, match="true or false"):
        parser.parse_overrides(["generator_noise=maybe"])
    with pytest.raises(C.ConfigError, match="key=value"):
        parser.parse_overrides(["ant"])
    with pytest.raises(C.ConfigError, match="no key before '='"):
        parser.parse_overrides(["=3"])


def test_a_word_without_equals_is_answered_with_the_key_it_belongs_to():
    """`run ant` means env=ant and `--env ant` is a key apart from its value; neither is a
    misspelt key (difflib alone offered `wandb` for `ant`). Capitals match by lower case (`ENV=ant`
    and `ANT` got no suggestion, or `wandb`)."""
    from td3fg_jax import sweep

    for argv, hint in ((["ant"], "Did you mean: env=ant?"), (["fast"], "Did you mean: recipe=fast?"),
                       (["td3fg_noise"], "Did you mean: method=td3fg_noise?"), (["ANT"], "Did you mean: env=ant?"),
                       (["ENV=ant"], "Did you mean: env, "), (["METHOD=td3"], "Did you mean: method?"),
                       (["--env", "ant"], "as one word: env=VALUE"), (["sedes"], "Did you mean: seeds")):
        with pytest.raises(C.ConfigError, match=re.escape(hint)) as raised:
            parser.parse_overrides(argv)
        assert "wandb" not in str(raised.value)
        with pytest.raises(C.ConfigError, match=re.escape(hint)):
            sweep.parse(argv)
    with pytest.raises(C.ConfigError, match=re.escape("as one word: sweep_dir=VALUE")):
        sweep.parse(["--sweep_dir"])


def test_typed_values():
    overrides = parser.parse_overrides(["T2=3e5", "total_steps=1e6", "actor_hidden=64-64", "generator_noise=true"])
    assert overrides == {"T2": 3e5, "total_steps": 1_000_000, "actor_hidden": (64, 64), "generator_noise": True}


def test_presets_set_switches_and_explicit_switches_win():
    config, _ = parser.resolve(parser.parse_overrides(["method=td3fg_noise"]))
    assert (config.bc_loss, config.generator_noise, config.demos_in_replay) == ("decay", True, False)
    config, _ = parser.resolve(parser.parse_overrides(["generator_noise=false", "method=td3fg_noise"]))
    assert config.generator_noise is False and config.bc_loss == "decay"
    config, _ = parser.resolve(parser.parse_overrides(["method=ddpgfd"]))
    assert config.demos_in_replay and config.replay_demo_select == "best" and config.replay_demo_transitions == 10_000
    config, _ = parser.resolve(parser.parse_overrides(["method=bc_finetune"]))
    assert config.actor_init == "generator" and config.uses_generator
    config, _ = parser.resolve(parser.parse_overrides(["method=td3"]))
    assert not config.uses_generator and not config.demos_in_replay


def test_invalid_combinations_are_explained():
    # both keys given: nothing is derived (tests/test_first_hour.py covers a derived eval_every)
    with pytest.raises(C.ConfigError, match="multiple of eval_every=1000"):
        parser.resolve(parser.parse_overrides(["total_steps=1234", "eval_every=1000"]))


def test_help_lists_every_key():
    text = parser.help_text()
    for key in C.ALL_KEYS:
        assert f"  {key} " in text
    for method in C.PRESETS:
        assert method in text


def help_rows(text: str) -> dict[str, tuple[str, str]]:
    """{key: (value as shown, source column)} of a help text's key table."""
    rows = {}
    for line in text.splitlines():
        name = line[2:28].strip()
        if line.startswith("  ") and name in C.ALL_KEYS:
            rows[name] = (line[29:43].strip(), line[44:61].strip())
    return rows


@pytest.mark.parametrize("argv", [[], ["env=walker2d"], ["env=halfcheetah", "method=td3", "total_steps=12345"],
                                  ["env=ant", "recipe=paper"]])
def test_help_shows_the_values_the_command_line_runs_and_where_each_comes_from(argv):
    """`run help KEYS` lists, for every key, the value `run KEYS` would train with (not the paper's
    field default) and its source: a key given, the method preset, the recipe for this env, the
    recipe's common value or schedule fraction, or a value derived to fit the keys given."""
    overrides = parser.parse_overrides(argv)
    config, hparams = parser.resolve(dict(overrides, quiet=True))
    rows = help_rows(parser.help_text(overrides))
    assert set(rows) == set(C.ALL_KEYS)
    resolved = {**C.flat_settings(config), **dataclasses.asdict(hparams), "quiet": False}
    for name, value in resolved.items():
        shown = parser.value_text(value) if isinstance(value, (tuple, bool)) else json.dumps(value)
        assert rows[name][0] == shown, name
    for name in overrides:
        assert rows[name][1] == "given"
    env, recipe = config.env, config.recipe
    if recipe == "fast":
        assert rows["tau"] == ("0.005", "recipe fast")
        assert rows["T3"][1] == "0.4 x total_steps"
        lr_source = f"fast on {env}" if env in C.RECIPE_ENV_VALUES["fast"] else "recipe fast"
        assert rows["actor_lr"] == (json.dumps(config_lr := hparams.actor_lr), lr_source) and config_lr in (1e-3, 3e-4)
    else:
        assert rows["tau"] == ("0.001", "") and rows["T3"] == ("300000.0", "")
    assert rows["bc_loss"][1] == f"method {config.method}"
    if "method" not in overrides:
        assert rows["method"] == ('"td3fg"', "auto: demos ship")
    if "total_steps=12345" in argv:
        assert rows["eval_every"] == ("4115", "derived")


def test_help_of_a_stored_run_shows_its_values(tmp_path):
    """`run help run_dir=RUN resume=true` shows what resuming RUN would train with: the stored
    values, a key given on the command line winning where a resume may change it."""
    from td3fg_jax.storage import layout
    from td3fg_jax.training import config_file
    config, hparams = parser.resolve(parser.parse_overrides(["env=pointmass", "actor_lr=0.0123", "quiet=true"]))
    os.makedirs(tmp_path / "run")
    with open(layout.config_path(str(tmp_path / "run")), "w") as f:
        json.dump(parser.to_json(config, hparams), f)
    overrides = parser.parse_overrides([f"run_dir={tmp_path / 'run'}", "resume=true", "total_steps=200000"])
    rows = help_rows(parser.help_text(overrides, config_file.resolve(dict(overrides, quiet=True))))
    assert rows["actor_lr"] == ("0.0123", "the stored run")
    assert rows["env"] == ('"pointmass"', "the stored run")
    assert rows["total_steps"] == ("200000", "given")


def test_json_round_trip():
    config, hparams = parser.resolve(parser.parse_overrides(["method=qfilter", "T1=123"]))
    assert parser.from_json(parser.to_json(config, hparams)) == (config, hparams)


def test_run_options_are_their_own_section_and_older_flat_files_still_load():
    config, hparams = parser.resolve(parser.parse_overrides(["method=td3fg", "total_steps=20000", "run_dir=runs/x",
                                                   "checkpoint_every=10000"]))
    blob = parser.to_json(config, hparams)
    assert "total_steps" not in blob["config"] and blob["run"]["total_steps"] == 20000
    assert "total_steps" not in C.program_settings(config)  # what the program cache keys on
    older = {"config": {**blob["config"], **blob["run"]}, "hparams": blob["hparams"]}  # before RunOptions
    assert parser.from_json(older) == (config, hparams)


def test_a_resume_may_change_run_options_but_no_program_setting():
    stored = parser.resolve(parser.parse_overrides(["method=td3", "total_steps=20000", "checkpoint_every=10000"]))
    config, _ = parser.resolve(parser.parse_overrides(["resume=true", "run_dir=r", "total_steps=40000",
                                             "checkpoint_every=20000", "quiet=true"]), stored)
    assert (config.run.total_steps, config.run.checkpoint_every, config.run.quiet) == (40000, 20000, True)
    assert C.program_settings(config) == C.program_settings(stored[0])
    with pytest.raises(C.ConfigError, match="batch_size: stored 256, given 64"):
        parser.resolve(parser.parse_overrides(["resume=true", "run_dir=r", "batch_size=64"]), stored)


def test_method_auto_picks_td3fg_only_when_demos_exist(tmp_path):
    assert parser.resolve(parser.parse_overrides(["env=pointmass"]))[0].method == "td3"
    assert parser.resolve(parser.parse_overrides(["env=pointmass", f"demos={tmp_path / 'd.npz'}"]))[0].method == "td3fg"
    for env in ("ant", "walker2d", "halfcheetah"):
        expected = "td3fg" if os.path.isfile(demo_io.shipped_path(env)) else "td3"
        config, _ = parser.resolve(parser.parse_overrides([f"env={env}"]))
        assert config.method == expected and config.bc_loss == ("decay" if expected == "td3fg" else "none")


def test_a_key_given_twice_to_a_sweep_is_told_how_its_values_are_separated():
    """Sizes are swept with '/', since ',' is inside one size (64,64)."""
    from td3fg_jax import sweep

    with pytest.raises(ConfigError, match="'/' separates the values of a swept size, like actor_hidden=64,64/256,256"):
        sweep.refuse_repeated_keys(["actor_hidden=8,8", "actor_hidden=16,16"])
    with pytest.raises(ConfigError, match="commas separate the values of a swept key"):
        sweep.refuse_repeated_keys(["tau=0.005", "tau=0.01"])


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
        parser.resolve(parser.parse_overrides(argv))


def test_a_bad_value_names_the_kind_expected_and_a_default_only_where_there_is_one():
    """A recipe sets actor_lr and the network sizes per recipe and env, so the error gives the paper
    recipe's value and points to `run help`, never "default is 0.0001" when the default run uses 3e-4;
    a key no recipe sets has one default. Numbers are asked for as numbers, whatever float() says."""
    messages = {}
    for arg in ("seeds=x", "actor_lr=abc", "actor_hidden=0,4", "quiet=maybe", "actor_lr="):
        with pytest.raises(ConfigError) as caught:
            parser.parse_overrides([arg])
        messages[arg] = str(caught.value)
    assert messages["seeds=x"].endswith("expected a whole number, like 1000 (default is 1)")
    assert "expected a number, like 3e-4 (0.0001 in recipe=paper; `run help` lists the default recipe's)" in messages["actor_lr=abc"]
    assert "(256,512,256 in recipe=paper; `run help`" in messages["actor_hidden=0,4"]
    assert messages["quiet=maybe"].endswith("(default is false)")
    assert "(0.0001 in recipe=paper" in messages["actor_lr="]
    assert not any("float" in m for m in messages.values())


def test_spaces_around_a_value_never_matter():
    """The documented rule: a value is read without the spaces around it, for every kind of key."""
    spaced = parser.resolve(parser.parse_overrides(["env= halfcheetah", "seeds= 3 ", "T1= 1e5", "generator_noise= true",
                                          "actor_hidden= 64,64"]))
    plain = parser.resolve(parser.parse_overrides(["env=halfcheetah", "seeds=3", "T1=1e5", "generator_noise=true",
                                         "actor_hidden=64,64"]))
    assert spaced == plain


def test_a_run_from_before_ou_dt_keeps_its_dt_of_one():
    config, hparams = parser.resolve({})
    blob = parser.to_json(config, hparams)
    del blob["format"]  # such a run was written before formats were recorded (format 1)
    del blob["hparams"]["ou_dt"]
    assert parser.from_json(blob)[1].ou_dt == 1.0
    del blob["config"]["batchrenorm"]  # format 1 has no batchrenorm either: it runs without it
    assert parser.from_json(blob)[0].batchrenorm is False


def test_a_run_records_its_command_as_a_user_types_it_with_no_machines_paths(tmp_path):
    package = os.path.dirname(os.path.abspath(td3fg_jax.__file__))
    home = os.path.dirname(package)
    typed = config_file.command_as_typed([os.path.join(package, "run.py"), "env=ant",
                                     f"run_dir={os.path.join(home, 'runs', 'a')}", f"demos={tmp_path}/d.npz"], home)
    assert typed == f"python -m td3fg_jax.run env=ant run_dir=runs/a demos={tmp_path}/d.npz"
    assert config_file.command_as_typed([os.path.join(package, "make_demos", "__main__.py"), "env=ant"], home) == \
        "python -m td3fg_jax.make_demos env=ant"
    assert config_file.command_as_typed([os.path.join(home, "benchmarks", "x.py"), "quick=true"], home) == \
        "python benchmarks/x.py quick=true"
