"""Shared fixtures.

- ``global_random_seed``: every seeded test must pass for any seed 0-99; the default run uses
  one seed (42), ``VOLPOSE_TEST_SEEDS=all`` runs all 100, ``VOLPOSE_TEST_SEEDS=3,7`` a list.
- ``shared_data``: the path to ``../shared/data``; tests that need it skip when it is absent
  (a user's clone has no such folder).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"


def _seeds() -> list[int]:
    spec = os.environ.get("VOLPOSE_TEST_SEEDS", "42")
    if spec == "all":
        return list(range(100))
    return [int(s) for s in spec.split(",") if s.strip()]


@pytest.fixture(params=_seeds())
def global_random_seed(request) -> int:
    return request.param


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip("../shared/data is absent (it is not part of the repository)")
    return SHARED_DATA


@pytest.fixture(scope="session")
def quick_bench(tmp_path_factory):
    """One ``volpose bench --quick`` run, ``(folder, exit code)``, shared by tests/test_bench.py
    and notebook 03 (a quick bench is minutes of compilation on two cores)."""
    from tracker.cli import main

    out = tmp_path_factory.mktemp("bench")
    return out, main(["bench", "--quick", "--out", str(out)])
