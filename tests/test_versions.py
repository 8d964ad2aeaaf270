"""The MuJoCo/MJX/Brax version check: a mismatched pair gets one line naming what to install."""
import warnings

import pytest

from td3fg_jax.config import ConfigError
from td3fg_jax.core import envs, versions


@pytest.fixture
def planted(monkeypatch):
    """Plant installed versions: planted({'mujoco': '4.1.0', ...}); the check runs afresh."""
    def plant(found: dict):
        monkeypatch.setattr(versions, "installed", lambda package: found.get(package))
        monkeypatch.setattr(versions, "_checked", False)
    yield plant
    versions._checked = False


def test_a_new_mujoco_beside_an_old_mjx_names_the_mujoco_to_install(planted):
    planted({"mujoco": "4.1.0", "mujoco-mjx": "3.17.0", "brax": "0.14.2"})
    with pytest.raises(ConfigError) as err:
        versions.check()
    text = str(err.value)
    assert "mujoco 4.1.0 with mujoco-mjx 3.17.0" in text
    assert f"install mujoco=={versions.TESTED_PAIRS[0][0]}" in text
    assert "\n" not in text


def test_the_check_runs_before_brax_is_imported_by_make(planted):
    planted({"mujoco": "4.1.0", "mujoco-mjx": "3.17.0", "brax": "0.14.2"})
    with pytest.raises(ConfigError, match="do not work together"):
        envs.make("ant")


def test_an_old_mujoco_beside_a_tested_mjx_and_a_missing_mjx(planted):
    tested_mujoco, tested_mjx = versions.TESTED_PAIRS[0]
    planted({"mujoco": "3.3.0", "mujoco-mjx": tested_mjx})
    with pytest.raises(ConfigError, match=f"install mujoco=={tested_mujoco}"):
        versions.check()
    planted({"mujoco": tested_mujoco, "mujoco-mjx": "3.3.0"})
    with pytest.raises(ConfigError, match=f"install mujoco-mjx=={tested_mjx}"):
        versions.check()
    planted({"mujoco": tested_mujoco})
    with pytest.raises(ConfigError, match="mujoco-mjx is not installed"):
        versions.check()


def test_a_lockstep_release_passes_with_a_warning_and_a_tested_set_silently(planted):
    planted({"mujoco": "9.9.0", "mujoco-mjx": "9.9.0", "brax": versions.TESTED_BRAX[0]})
    with pytest.warns(UserWarning, match="not tested with mujoco/mujoco-mjx 9.9.0/9.9.0"):
        versions.check()
    tested_mujoco, tested_mjx = versions.TESTED_PAIRS[0]
    planted({"mujoco": tested_mujoco, "mujoco-mjx": tested_mjx, "brax": versions.TESTED_BRAX[0]})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        versions.check()


def test_the_installed_set_is_a_tested_one():
    """What the README's install command gave here is a set this package was tested with: a new
    upstream release that slips past the constraints file fails CI, not a user."""
    pair = (versions.installed("mujoco"), versions.installed("mujoco-mjx"))
    assert pair in versions.TESTED_PAIRS, pair
    assert versions.installed("brax") in versions.TESTED_BRAX
