"""The datasets that ship in td3fg_jax/data: valid for their env, small, and as documented."""
import glob
import os
import re

import numpy as np
import pytest

from td3fg_jax.data import demos as demo_io

DATA = os.path.join(os.path.dirname(__file__), "..", "td3fg_jax", "data")
SIZES = {"ant": (27, 8), "walker2d": (17, 6), "halfcheetah": (17, 6)}  # Brax observation/action sizes
QUALITY = os.path.join(os.path.dirname(__file__), "..", "experiments", "results", "demo_quality.md")
SHIPPED = sorted(glob.glob(os.path.join(DATA, "*.npz")))


@pytest.mark.parametrize("path", SHIPPED, ids=[os.path.basename(p) for p in SHIPPED])
def test_shipped_dataset_matches_its_documentation(path):
    env = os.path.basename(path)[:-4]
    data = demo_io.load(path, *SIZES[env])
    assert data.metadata["env"] == env and data.num_episodes == 100
    assert os.path.getsize(path) < 10e6
    tiers = {t["tier"] for t in data.metadata["trajectories"]}
    assert tiers == {"good", "mediocre", "poor"}
    row = next(line for line in open(QUALITY) if line.startswith(f"| {env} |"))
    cells = [c.strip() for c in row.strip().strip("|").split("|")]
    assert int(cells[1]) == data.num_episodes and int(cells[2].replace(",", "")) == len(data.rewards)
    documented = [float(x) for x in re.findall(r"-?\d+\.\d", cells[3])]
    r = data.episode_returns
    np.testing.assert_allclose(documented, [r.min(), r.mean(), r.max()], atol=0.051)


def test_the_list_of_shipped_demo_envs_matches_the_files():
    import glob
    import os

    from td3fg_jax import config as C

    folder = os.path.dirname(demo_io.shipped_path("ant"))
    assert sorted(os.path.basename(p)[:-4] for p in glob.glob(os.path.join(folder, "*.npz"))) == \
        sorted(C.SHIPPED_DEMO_ENVS)
