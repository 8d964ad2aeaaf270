"""The command line: `key=value` words to typed settings (with did-you-mean and the hints a
researcher from other TD3/SAC code needs), their resolution into a `Config` and `Hparams`
(defaults < recipe < method preset < explicit keys, then the keys that must fit each other), and
`help`'s listing of every key with the value a run uses and where it comes from; and config.json,
which stores the same keys: its formats (what each added, and how a stored run of an older one reads).
"""
from __future__ import annotations

import dataclasses
import difflib
import json
import math
import os
import re
import sys
from typing import Any

from td3fg_jax.config import (PRESETS, RECIPE_ENV_VALUES, RECIPE_SCHEDULE_FRACTIONS, RECIPES, SHIPPED_DEMO_ENVS,
                              recipe_values, validate)
from td3fg_jax.core.settings import (ALL_KEYS, CONFIG_FIELDS, ENV_NAMES, HPARAM_FIELDS, MAX_INT, PLAYGROUND_PREFIX,
                                     PROGRAM_FIELDS, RUN_FIELDS, Config, ConfigError, Hparams, RunOptions,
                                     flat_settings, make_config, program_settings)


def suggest(word: str, options) -> str:
    # by lower case: `ENV=ant` shares no letter with `env` as written, and keys and choices are lower case
    by_lower = {str(option).lower(): option for option in options}
    close = difflib.get_close_matches(word.lower(), list(by_lower), n=3, cutoff=0.5)
    return f" Did you mean: {', '.join(str(by_lower[c]) for c in close)}?" if close else ""


def not_key_value_error(arg: str, fields: dict | None = None) -> ConfigError:
    """The error for an argument without '=': `ant` is most likely env=ant (a value of a key with
    choices), `--env` the start of `--env ant` (the key written apart from its value), and
    anything else a misspelt key."""
    fields = ALL_KEYS if fields is None else fields
    word = arg.strip()
    name = word.lstrip("-")
    if name in fields:
        hint = f" Write a key and its value as one word: {name}=VALUE."
    else:
        def choices(spec):
            return spec.metadata["choices"] or (("auto", *PRESETS) if spec is ALL_KEYS["method"] else ())

        owners = [(key, choice) for key, spec in fields.items() for choice in choices(spec)
                  if str(choice).lower() == word.lower()]  # `Ant` is env=ant too
        hint = (f" Did you mean: {', '.join(f'{key}={choice}' for key, choice in owners)}?" if owners
                else suggest(name, fields))
    return ConfigError(f"expected key=value, got {arg!r}.{hint} Run with 'help' for every key.")


# Names a researcher brings from the paper or from other TD3/SAC code (sfujim/TD3, Stable-Baselines3,
# CleanRL, Brax, rejax), which spelling distance cannot map: the paper's alpha/beta/gamma are its
# schedules, not SAC's temperature or the discount. Each hint names the keys that do the job.
KEY_HINTS = {
    "gamma": "the discount factor is `discount`; the paper's gamma(t), the BC-loss decay, is set by T3 (its start by c_bc)",
    "alpha": "the paper's alpha(t), the OU-noise weight, is set by T1; SAC's temperature starts at `init_temperature`",
    "beta": "the paper's beta(t), the generator-noise weight, is set by T2",
    "lr": "the rates are `actor_lr` and `critic_lr` (and `bc_lr` for the generator)",
    "learning_rate": "the rates are `actor_lr` and `critic_lr` (and `bc_lr` for the generator)",
    "polyak": "the target update rate is `tau` (polyak = 1 - tau)",
    "policy_freq": "the actor updates every `policy_delay` critic updates",
    "policy_noise": "target policy smoothing is `target_noise` (clipped at `target_noise_clip`)",
    "noise_clip": "target policy smoothing is clipped at `target_noise_clip`",
    "expl_noise": ("exploration is OU noise of scale `ou_sigma`; `ou_theta=1 ou_dt=1` makes it i.i.d. Gaussian, "
                   "and T1 sets how fast its weight decays (T1=1e9 keeps it)"),
    "total_timesteps": "the env-step budget per seed is `total_steps`",
    "num_timesteps": "the env-step budget per seed is `total_steps`",
    "max_timesteps": "the env-step budget per seed is `total_steps`",
    "start_timesteps": "random steps before learning are `warmup_steps`",
    "start_steps": "random steps before learning are `warmup_steps`",
    "learning_starts": "random steps before learning are `warmup_steps`",
    "eval_freq": "evaluations come every `eval_every` env steps",
    "replay_size": "the replay capacity is `buffer_size`",
    "utd": "gradient updates per env step are `updates_per_step`",
    "utd_ratio": "gradient updates per env step are `updates_per_step`",
    "grad_updates_per_step": "gradient updates per env step are `updates_per_step`",
    "bc_weight": "the BC-loss weight starts at `c_bc` and decays to 0 at T3",
    "device": "JAX picks the device: set JAX_PLATFORMS=cpu (or cuda) in the environment",
    "output_dir": "a run's folder is `run_dir`",
    "log_dir": "a run's folder is `run_dir` (metrics, checkpoints and the curve go there)",
    "save_dir": "a run's folder is `run_dir` (metrics, checkpoints and the curve go there)",
}


def _unknown_key_help(key: str, fields) -> str:
    """' Did you mean: ...?' by spelling, or the hint of KEY_HINTS where one names this CLI's keys."""
    hint = KEY_HINTS.get(key.lower())
    if hint and all(name in fields for name in re.findall(r"`([a-z_0-9]+)`", hint)):
        return f" In td3fg_jax {hint}."
    return suggest(key, fields)


def default_note(name: str, default: Any) -> str:
    """What an error says a key's default is. A key that a recipe sets has no single default (it
    depends on recipe and env): the note gives the paper recipe's value and points to `run help`."""
    shown = repr(default) if isinstance(default, str) else value_text(default)
    set_by_recipes = {key for values in RECIPES.values() for key in values} | {
        key for per_env in RECIPE_ENV_VALUES.values() for values in per_env.values() for key in values}
    if name in set_by_recipes:
        return f"{shown} in recipe=paper; `run help` lists the default recipe's"
    return f"default is {shown}"


def _number(text: str, expected: str) -> float:
    try:
        return float(text)
    except ValueError:  # float()'s own message would name float, even for an int key
        raise ValueError(f"expected {expected}") from None


def _parse_value(name: str, text: str, default: Any, choices, help: str = "") -> Any:
    kind = type(default)
    try:
        if kind is bool:
            low = text.strip().lower()
            if low in ("1", "true", "yes", "on"):
                return True
            if low in ("0", "false", "no", "off"):
                return False
            raise ValueError("expected true or false")
        if kind is int:
            number = _number(text, "a whole number, like 1000")
            if not math.isfinite(number):
                raise ValueError("expected a finite whole number")
            if not number.is_integer():
                raise ValueError("expected a whole number")
            if abs(number) > MAX_INT:
                # the training program's keys are bounded by its int32 counters; another command's
                # (the report's reps, make_demos' episodes) by what its own help says it counts
                if name in ALL_KEYS or not help:
                    raise ValueError(f"at most {MAX_INT:,} (what the compiled program's int32 counters hold)")
                raise ValueError(f"expected {help}, and at most {MAX_INT:,} in any case")
            return int(number)
        if kind is float:
            value = _number(text, "a number, like 3e-4")
            if not math.isfinite(value):
                raise ValueError("expected a finite number")
            return value
        if kind is tuple:
            # layer sizes (actor_hidden=256,512,256, or 256-512-256), or other whole numbers (make_demos' mix)
            layers = name.endswith("hidden")
            expected = ("positive layer sizes like 256,512,256" if layers else
                        "whole numbers of 0 or more like " + ",".join(map(str, default)))
            parts = text.replace("-", ",").replace("x", ",").split(",")
            if any(not p.strip() for p in parts):  # "-16" or "64,,64": a sign or a missing size, not a size
                raise ValueError(f"expected {expected}")
            sizes = tuple(int(p) for p in parts)
            if not sizes or min(sizes) < (1 if layers else 0):
                raise ValueError(f"expected {expected}")
            return sizes
        value = text
    except (ValueError, OverflowError) as err:
        shown = text if len(text) <= 40 else text[:37] + "..."
        raise ConfigError(f"bad value for {name}={shown!r}: {err} ({default_note(name, default)})") from None
    if choices is ENV_NAMES and value.startswith(PLAYGROUND_PREFIX) and len(value) > len(PLAYGROUND_PREFIX):
        return value  # checked when the env is made: the task list is the installed package's
    if choices is not None and value not in choices:
        raise ConfigError(f"bad value for {name}={value!r}: choose one of {', '.join(choices)}.{suggest(value, choices)}")
    return value


def parse_overrides(argv: list[str], fields: dict | None = None, later_wins: bool = False) -> dict[str, Any]:
    """Turn ['env=ant', 'seeds=8', ...] into a typed dict, refusing unknown keys and bad values.
    `fields` (name -> dataclass field made with `_field`) defaults to the trainer's keys. A key given
    twice is an error, unless `later_wins` (for argument lists composed in code: defaults, then
    the user's keys)."""
    fields = ALL_KEYS if fields is None else fields
    overrides: dict[str, Any] = {}
    for arg in argv:
        if "=" not in arg:
            raise not_key_value_error(arg, fields)
        key, text = arg.split("=", 1)
        key, text = key.strip().lstrip("-"), text.strip()  # the rule: spaces around a value never matter
        if not key:  # `=3`: a value that lost its key
            raise ConfigError(f"{arg!r} has no key before '=': write a key and its value as one word, "
                              "like seeds=3 (no spaces around '=')")
        if key not in fields:
            raise ConfigError(f"unknown config key {key!r}.{_unknown_key_help(key, fields)} Run with 'help' for every key.")
        if key in overrides and not later_wins:
            raise ConfigError(f"{key} is given twice ({key}={overrides[key]!r} and {arg!r}); give it once")
        try:
            text.encode("utf-8")
        except UnicodeEncodeError:  # bytes the locale could not decode: every file that records the value would fail
            raise ConfigError(f"{key}= holds bytes that are not UTF-8 text ({text.encode('utf-8', 'replace')!r}); "
                              "the run records its settings as UTF-8 JSON: give a name in UTF-8") from None
        if not text and not isinstance(fields[key].default, str):
            raise ConfigError(f"{key}= needs a value ({default_note(key, fields[key].default)})")
        spec = fields[key]
        choices = spec.metadata["choices"]
        if key == "method" and fields is ALL_KEYS:
            choices = ("auto", *PRESETS)
        if spec.metadata.get("path"):
            text = os.path.expanduser(text)
        overrides[key] = _parse_value(key, text, spec.default, choices, spec.metadata.get("help", ""))
    return overrides


def value_text(value: Any) -> str:
    """A Python setting as the command line writes it (true/false, 256,256, str() of the rest)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (tuple, list)):
        return ",".join(map(str, value))
    return str(value)


def keyword_overrides(settings: dict) -> dict[str, Any]:
    """Python keyword settings (`seeds=5, actor_hidden=(64, 64), quiet=True`) as parsed overrides,
    checked as the command line's are."""
    return parse_overrides([f"{key}={value_text(value)}" for key, value in settings.items()])


def fields_help(fields: dict, values: dict | None = None, sources: dict | None = None) -> list[str]:
    """One line per key: its name, its value (`values`, else the field default), where the value
    comes from (`sources`, when given), its help and its choices."""
    lines = []
    for name, spec in fields.items():
        value = spec.default if values is None else values[name]
        shown = value_text(value) if isinstance(value, (tuple, list, bool)) else json.dumps(value)
        choices = spec.metadata["choices"] or (("auto", *PRESETS) if name == "method" else None)
        extra = f" [{'|'.join(choices)}]" if choices else ""
        source = "" if sources is None else f"{sources.get(name, ''):<17} "
        lines.append(f"  {name:<26} {shown:<14} {source}{spec.metadata['help']}{extra}")
    return lines


def resolve(overrides: dict[str, Any], stored: tuple[Config, Hparams] | None = None) -> tuple[Config, Hparams]:
    """Defaults, then the method preset, then explicit overrides; then validate.
    With resume=true, `stored` (the run folder's config, which `config_file.resolve` reads) replaces
    the defaults and the preset."""
    if overrides.get("resume"):
        if stored is None:
            raise ConfigError("resume=true continues a stored config: resolve it with td3fg_jax.training.resume.resolve, "
                              "which reads run_dir's config.json")
        return resolve_resume(overrides, stored)
    config_kwargs = {k: v for k, v in overrides.items() if k in CONFIG_FIELDS}
    hparam_kwargs = {k: v for k, v in overrides.items() if k in HPARAM_FIELDS}
    method = config_kwargs.get("method", Config.method)
    if method == "auto":
        env = config_kwargs.get("env", Config.env)
        method = "td3fg" if config_kwargs.get("demos") or env in SHIPPED_DEMO_ENVS else "td3"
        config_kwargs["method"] = method
    if method not in PRESETS:
        raise ConfigError(f"unknown method {method!r}: choose one of {', '.join(PRESETS)}.{suggest(method, PRESETS)}")
    # defaults < recipe (its common values, then its values for this env) < method preset < explicit keys
    recipe = recipe_values(config_kwargs.get("recipe", Config.recipe), config_kwargs.get("env", Config.env))
    preset = {**recipe, **PRESETS[method]}
    merged = {**{k: v for k, v in preset.items() if k in CONFIG_FIELDS}, **config_kwargs}
    merged_hparams = {**{k: v for k, v in preset.items() if k in HPARAM_FIELDS}, **hparam_kwargs}
    total_steps = merged.get("total_steps", RunOptions.total_steps)
    for name, fraction in RECIPE_SCHEDULE_FRACTIONS.get(merged.get("recipe", Config.recipe), {}).items():
        merged_hparams.setdefault(name, float(round(fraction * total_steps)))
    notices = derive_coupled(merged, set(config_kwargs))
    config, hparams = make_config(merged), Hparams(**merged_hparams)
    if notices and not config.run.quiet:
        print("[config] " + "; ".join(notices))
    validate(config, hparams)
    evaluations = config.run.total_steps // config.eval_every
    if evaluations > MANY_EVALUATIONS and not config.run.quiet:
        # allowed (a probe run may want it), but most likely a typo: one chunk and one evaluation per eval_every
        print(f"[config] warning: eval_every={config.eval_every} gives {evaluations:,} evaluations of "
              f"{config.eval_episodes} episodes each in total_steps={config.run.total_steps:,}, with one compiled-"
              f"chunk call per evaluation, which will most likely cost more than the training itself. eval_every "
              f"counts env steps (default {Config.eval_every:,})", file=sys.stderr)
    return config, hparams


MANY_EVALUATIONS = 1000  # the paper's 750k steps at the default spacing evaluate 150 times


def derive_coupled(merged: dict, explicit: set) -> list[str]:
    """Fit the keys that must divide or bound each other (eval_every, checkpoint_every, warmup_steps,
    bc_chunk) to the ones given, changing only keys that were not given explicitly; returns one
    notice per change. Keys given explicitly that still conflict are refused by validate()."""
    get = lambda name: merged.get(name, CONFIG_FIELDS[name].default)
    notices = []

    def derive(name, value, why):
        notices.append(f"{name}={value} ({why}; was {get(name)})")
        merged[name] = value

    total, num_envs = get("total_steps"), get("num_envs")
    if min(total, num_envs, get("eval_every"), get("bc_steps"), get("bc_chunk")) <= 0:
        return notices  # validate() names the value that must be positive
    if "eval_every" not in explicit and (total % get("eval_every") or get("eval_every") % num_envs):
        # the fewest chunks, at least as many as the default spacing gives, that split total_steps evenly
        # into chunks of whole env iterations
        start = max(1, -(-total // get("eval_every")))
        for chunks in range(start, min(total, start + 100_000) + 1):
            if total % chunks == 0 and (total // chunks) % num_envs == 0:
                derive("eval_every", total // chunks, f"evaluations split total_steps={total} evenly")
                break
    elif "total_steps" not in explicit and total % get("eval_every"):
        derive("total_steps", -(-total // get("eval_every")) * get("eval_every"),
               f"a multiple of eval_every={get('eval_every')}")
    every, total = get("eval_every"), get("total_steps")
    if "checkpoint_every" not in explicit and get("checkpoint_every") % every:
        if get("checkpoint_every") >= total:  # the last chunk always checkpoints: nothing changes, nothing to say
            merged["checkpoint_every"] = total
        else:
            derive("checkpoint_every", -(-get("checkpoint_every") // every) * every, f"a multiple of eval_every={every}")
    if "warmup_steps" not in explicit and get("warmup_steps") > total // 2:
        derive("warmup_steps", total // 10, f"a tenth of total_steps={total}, so that the run learns")
    if "bc_chunk" not in explicit and get("bc_steps") % get("bc_chunk"):
        derive("bc_chunk", math.gcd(get("bc_steps"), get("bc_chunk")), f"divides bc_steps={get('bc_steps')}")
    return notices


def resolve_resume(overrides: dict[str, Any], stored: tuple[Config, Hparams]) -> tuple[Config, Hparams]:
    """For resume=true: the stored config, whose program settings must be the ones given; the run
    options and the traced settings (Hparams) may change: the run continues from the checkpoint
    with the new values, and config.json's command list records the change."""
    stored_config, stored_hparams = stored
    run_dir = overrides.get("run_dir", "")
    stored_program = program_settings(stored_config)
    changed = [f"{k}: stored {stored_program[k]!r}, given {v!r}" for k, v in overrides.items()
               if k in PROGRAM_FIELDS and _json_shaped(v) != stored_program[k]]
    if changed:
        raise ConfigError("resume=true continues the stored config: its program settings may not change (the run "
                          "options " + ", ".join(RUN_FIELDS) + " and the traced settings may), but these differ:"
                          "\n  - " + "\n  - ".join(changed))
    merged = {**flat_settings(stored_config), **dataclasses.asdict(stored_hparams), **overrides, "resume": True,
              "run_dir": run_dir}
    config = make_config(merged)
    hparams = Hparams(**{k: v for k, v in merged.items() if k in HPARAM_FIELDS})
    validate(config, hparams)
    return config, hparams


def _json_shaped(value):
    return list(value) if isinstance(value, tuple) else value


# The format of a stored config (config.json of a run or sweep folder, a checkpoint's record). Format
# 1 is every folder written before formats were recorded (to 89b73a5, 2026-12-24): it has no
# "format" entry. Each later format lists the keys it added, with the value that reproduces what a
# run of an earlier format did; a key missing from a folder of the format that has it is damage.
FORMAT_VERSION = 3


KEYS_ADDED_IN_FORMAT = {
    2: {"actor_layernorm": False, "batchrenorm": False, "batchrenorm_warmup": 100_000, "batchrenorm_momentum": 0.99,
        "critic_residual": False, "actor_residual": False, "adam_b1": 0.9},  # 7e82363
    3: {"normalize_q": False, "residual_actor": False, "residual_scale": 0.5, "generator_warmup": 0,
        "handover_gate": False, "gate_share": 0.8, "eval_hybrid": False},
}


def to_json(config: Config, hparams: Hparams) -> dict:
    """config.json's settings: the format, the program's static keys, the run options, the traced keys."""
    return {"format": FORMAT_VERSION, "config": program_settings(config), "run": dataclasses.asdict(config.run),
            "hparams": dataclasses.asdict(hparams)}


def stored_format(blob: dict) -> int:
    """The format a stored config was written in (1: before formats were recorded); a newer
    format than this code's is refused: its keys may mean what this version cannot do."""
    version = blob.get("format", 1)
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise ConfigError(f"stored config has format={version!r}, where a whole number from 1 belongs: it was "
                          "edited or damaged")
    if version > FORMAT_VERSION:
        raise ConfigError(f"written by a newer td3fg_jax (format {version}; this one reads formats 1 to "
                          f"{FORMAT_VERSION}): upgrade to resume or read it (pip install -U td3fg_jax, or pull and "
                          "reinstall the clone)")
    return version


def keys_of_older_formats(version: int) -> dict[str, Any]:
    """The keys a folder of format `version` lacks by design, with the values its runs used."""
    values = dict(BEHAVIOUR_OF_OLDER_RUNS) if version == 1 else {}
    for later in range(version + 1, FORMAT_VERSION + 1):
        values.update(KEYS_ADDED_IN_FORMAT[later])
    return values


def from_json(blob: dict) -> tuple[Config, Hparams]:
    """A stored config back, checked as a command line is: every key present (a key added after the
    run was written takes the value that reproduces what the run did), every value of its key's type
    and range. A damaged or edited config.json is refused, never filled in with today's defaults."""
    if not isinstance(blob, dict) or not isinstance(blob.get("config"), dict) or not isinstance(blob.get("hparams"), dict):
        raise ConfigError("stored config has no 'config' and 'hparams' sections")
    if not isinstance(blob.get("run", {}), dict):
        raise ConfigError("stored config's 'run' section is not a mapping")
    # before RunOptions (2026-12-17) the run options were stored among the "config" keys
    config_dict, hparams = {**blob["config"], **blob.get("run", {})}, dict(blob["hparams"])
    unknown = (set(config_dict) - set(CONFIG_FIELDS)) | (set(hparams) - set(HPARAM_FIELDS))
    if unknown:
        raise ConfigError(f"stored config has keys this version does not know: {sorted(unknown)}")
    for name, value in keys_of_older_formats(stored_format(blob)).items():
        (config_dict if name in CONFIG_FIELDS else hparams).setdefault(name, value)
    missing = sorted((set(CONFIG_FIELDS) - set(config_dict)) | (set(HPARAM_FIELDS) - set(hparams)))
    if missing:
        raise ConfigError(f"stored config lacks {', '.join(missing)}: it was edited or damaged, and today's "
                          "defaults would change the run; restore the key from the run's command list")

    def text(name, value):
        spec = ALL_KEYS[name]
        kind = type(spec.default)
        good = (isinstance(value, bool) if kind is bool else isinstance(value, str) if kind is str else
                isinstance(value, (list, tuple)) and all(isinstance(v, int) and not isinstance(v, bool) for v in value)
                if kind is tuple else isinstance(value, (int, float)) and not isinstance(value, bool))
        if not good or (kind is int and isinstance(value, float) and not value.is_integer()):
            expected = {bool: "true or false", str: "text", tuple: "a list of whole numbers", int: "a whole number",
                        float: "a number"}[kind]
            raise ConfigError(f"stored config has {name}={value!r}, where {expected} belongs: it was edited or damaged; "
                              "restore the value from the run's command list (its \"commands\")")
        return ("true" if value else "false") if kind is bool else ",".join(map(str, value)) if kind is tuple \
            else repr(value) if kind is float else str(value)

    typed = parse_overrides([f"{name}={text(name, value)}" for name, value in {**config_dict, **hparams}.items()])
    config = make_config(typed)
    return config, Hparams(**{k: v for k, v in typed.items() if k in HPARAM_FIELDS})


# Keys added to format 1 after runs were stored without them, with the value that reproduces those
# runs (format 1 folders take them; later formats list theirs in KEYS_ADDED_IN_FORMAT): a run
# written before ou_dt existed stepped its OU process with dt = 1; before recipe and normalize_obs,
# every run was the paper recipe with raw observations.
BEHAVIOUR_OF_OLDER_RUNS = {"ou_dt": 1.0, "recipe": "paper", "normalize_obs": False, "generator_eval_episodes": 30,
                           "wandb": False, "wandb_mode": "offline", "wandb_project": "td3fg_jax"}


def value_sources(overrides: dict[str, Any], config: Config, values: dict[str, Any]) -> dict[str, str]:
    """Where each resolved value (`values`, by key) came from, in resolve()'s order: the key given,
    the method preset, the recipe's value for this env, the recipe's common value or schedule
    fraction, or a value derived to fit the keys given (derive_coupled); keys absent are the
    field default (the paper's value, where the paper has one)."""
    recipe, env, method = config.recipe, config.env, config.method
    sources = {"method": "auto: no demos" if method != "td3fg" else "auto: demos given" if config.demos else "auto: demos ship"}
    for name in RECIPES[recipe]:
        sources[name] = f"recipe {recipe}"
    for name, fraction in RECIPE_SCHEDULE_FRACTIONS.get(recipe, {}).items():
        sources[name] = f"{fraction:g} x total_steps"
    for name in RECIPE_ENV_VALUES.get(recipe, {}).get(env, {}):
        sources[name] = f"{recipe} on {env}"
    for name in PRESETS[method]:
        sources[name] = f"method {method}"
    from_recipe = recipe_values(recipe, env)
    layered = {**{name: spec.default for name, spec in ALL_KEYS.items()}, **from_recipe, **PRESETS[method]}
    for name, value in values.items():
        if name in RECIPE_SCHEDULE_FRACTIONS.get(recipe, {}) and name not in from_recipe:
            continue
        expected = tuple(layered[name]) if isinstance(layered[name], list) else layered[name]
        if value != expected and name != "method":
            sources[name] = "derived"  # derive_coupled fitted it to the keys given
    if config.run.resume:
        sources = {name: "the stored run" for name in values}
    for name in overrides:
        sources[name] = "given"
    return sources


def help_text(overrides: dict[str, Any] | None = None, resolved: tuple[Config, Hparams] | None = None) -> str:
    """Every key with the value the command line `overrides` resolves to (`resolved`; by default
    the plain `python -m td3fg_jax.run`), where that value comes from, and its help."""
    overrides = overrides or {}
    config, hparams = resolved or resolve(dict(overrides, quiet=True))
    values = {**flat_settings(config), **dataclasses.asdict(hparams)}
    values["quiet"] = overrides.get("quiet", RunOptions.quiet)  # resolved quietly, shown as the command line has it
    command = " ".join(["python -m td3fg_jax.run", *(f"{k}={value_text(v)}" for k, v in overrides.items())])
    lines = ["Usage: python -m td3fg_jax.run key=value ...", "", "Methods: " + ", ".join(PRESETS), "",
             f"Values: what `{command}` runs (env={config.env}, recipe={config.recipe}, method={config.method}).",
             "The column after each value says where it comes from: given, the method preset, the recipe (its",
             "value for this env, its common value, or a fraction of total_steps), derived to fit the keys given,",
             "or blank: the key's own default (the paper's value, where the paper has one). `help env=walker2d",
             "method=td3 ...` shows another command's values, `help run_dir=RUN resume=true` a stored run's;",
             "recipe=paper gives the paper's settings. Keys you give win over the recipe and the method.", ""]
    sources = value_sources(overrides, config, values)
    for title, fields in (("Static settings (recompile when changed)", PROGRAM_FIELDS),
                          ("Run options (how the run is driven; a resume may change them)", RUN_FIELDS),
                          ("Traced hyperparameters (vmappable)", HPARAM_FIELDS)):
        lines += [title + ":", *fields_help(fields, values, sources), ""]
    return "\n".join(lines)
