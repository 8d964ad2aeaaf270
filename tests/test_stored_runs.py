"""Runs written by earlier versions resume on this one. tests/fixtures/format1_td3_pointmass is a run
folder as 89b73a5 (format 1, before formats were recorded) wrote it, stopped at step 400 of 600,
with the rows that commit's code wrote when it continued the run to the end (expected_metrics/);
tests/fixtures/make_stored_run.py built both."""
import csv
import json
import os
import shutil

import pytest
from probes import small

from td3fg_jax import parser
from td3fg_jax.config import ConfigError
from td3fg_jax.training import trainer as train

FIXTURES = os.path.join(os.path.dirname(__file__), "fixtures")
FORMAT1 = os.path.join(FIXTURES, "format1_td3_pointmass")
KEYS = ("seeds=2", "method=td3", "normalize_obs=true", "total_steps=600", "checkpoint_every=200")


def rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def assert_same_cell(want: str, have: str, where: str) -> None:
    """Counters exactly; real numbers to float32 rounding. The expected rows were written on another
    machine, and another CPU's XLA build rounds a float32 matmul differently in its last bits (q_mean
    -0.969263136 there, -0.969263077 on a 2-core AMD EPYC): bitwise equality holds on one machine
    (tests/test_train.py), not across machines. A resume that went wrong (another state, another
    schedule step) moves these by far more than 1e-5."""
    if want.lstrip("-").isdigit():
        assert have == want, where
    elif want == "nan":
        assert have == "nan", where
    else:
        assert abs(float(have) - float(want)) <= 1e-5 * max(1.0, abs(float(want))), (where, want, have)


def copy_of(fixture, tmp_path):
    shutil.copytree(os.path.join(fixture, "run"), tmp_path / "run")
    return tmp_path / "run"


def test_a_format_1_run_resumes_with_the_rows_the_code_that_wrote_it_would_write(tmp_path):
    run_dir = copy_of(FORMAT1, tmp_path)
    config, hparams = small(*KEYS, f"run_dir={run_dir}", "resume=true")
    assert not config.batchrenorm and config.adam_b1 == 0.9  # the keys added since take their off values
    train.train(config, hparams)
    for seed in (0, 1):
        expected = rows(os.path.join(FORMAT1, "expected_metrics", f"seed_{seed}.csv"))
        got = rows(run_dir / "metrics" / f"seed_{seed}.csv")
        assert [r["env_steps"] for r in got] == ["0", "200", "400", "600"]
        for want, have in zip(expected, got):  # every column the old code wrote but the clock
            where = f"seed {seed}, env step {want['env_steps']}"
            assert set(want) <= set(have), where
            for key in set(want) - {"wall_s"}:
                assert_same_cell(want[key], have[key], f"{where}, {key}")
    assert json.loads((run_dir / "config.json").read_text())["format"] == parser.FORMAT_VERSION  # rewritten on resume


def test_a_folder_of_a_newer_format_is_refused_and_left_as_it_was(tmp_path):
    run_dir = copy_of(FORMAT1, tmp_path)
    blob = json.load(open(run_dir / "config.json"))
    blob["format"] = parser.FORMAT_VERSION + 1
    (run_dir / "config.json").write_text(json.dumps(blob))
    before = (run_dir / "config.json").read_bytes()
    with pytest.raises(ConfigError, match=rf"written by a newer td3fg_jax \(format {parser.FORMAT_VERSION + 1};"):
        small(*KEYS, f"run_dir={run_dir}", "resume=true")
    assert (run_dir / "config.json").read_bytes() == before
