"""Shared fixtures: the real Argoverse 2 sample (read in place) and synthetic scenes."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("FFINET_SHARED", REPO.parent / "shared")) / "data"
SHARED_AV2 = SHARED_DATA / "av2"
SAMPLE_ID = "0a1e6f0a-1817-4a98-b02e-db8c9327d151"


@pytest.fixture(scope="session")
def sample_dir() -> Path:
    """The shared real scenario folder; tests skip (with the reason) where it is absent."""
    folder = SHARED_AV2 / SAMPLE_ID
    if not folder.is_dir():
        pytest.skip(f"shared Argoverse 2 sample not found at {folder} "
                    "(set FFINET_SHARED to the folder holding data/av2)")
    return folder


@pytest.fixture(scope="session")
def real_roots():
    """The shared folders of real Argoverse 2 scenario folders (``av2``, ``av2-more``), those present."""
    roots = [p for p in (SHARED_DATA / "av2", SHARED_DATA / "av2-more") if p.is_dir()]
    if not roots:
        pytest.skip(f"no shared real Argoverse 2 scenes under {SHARED_DATA} (set FFINET_SHARED)")
    return roots


@pytest.fixture(scope="session")
def sample_files(sample_dir):
    from ffinet_pyg.data import find_scenario_files

    return find_scenario_files(sample_dir)


@pytest.fixture(scope="session")
def av2_sample(sample_files):
    """av2's own objects for the sample: the reference the fast path is tested against."""
    from av2.datasets.motion_forecasting.scenario_serialization import load_argoverse_scenario_parquet
    from av2.map.map_api import ArgoverseStaticMap

    parquet, map_json = sample_files
    return load_argoverse_scenario_parquet(parquet), ArgoverseStaticMap.from_json(map_json)


@pytest.fixture()
def synthetic_root(tmp_path) -> Path:
    """A dataset root with split ``train`` holding three small synthetic scenes."""
    from ffinet_pyg.data.synthetic import write_synthetic_scenario

    for i in range(3):
        write_synthetic_scenario(tmp_path / "train", f"syn-{i:03d}", seed=i, num_agents=12,
                                 num_roads=3, segments_per_lane=5)
    return tmp_path
