"""Shared test helpers: where the recorded ground truth lives.

Fixtures default to ../shared/fixtures beside the repository (as CI lays them out);
MAPF_GPT_FIXTURES overrides the folder.
"""
import json
import os
from functools import lru_cache
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FIXTURES = Path(os.environ.get("MAPF_GPT_FIXTURES", REPO.parent / "shared" / "fixtures"))


@lru_cache(maxsize=None)
def _read_jsonl(name: str) -> tuple:
    path = FIXTURES / name
    if not path.exists():
        pytest.fail(f"fixture file {path} is missing (set MAPF_GPT_FIXTURES to its folder)")
    with open(path) as f:
        return tuple(json.loads(line) for line in f)


@pytest.fixture(scope="session")
def load_fixture():
    """load_fixture('pogema_soft_steps.jsonl') -> tuple of case dicts (cached, do not mutate)."""
    return _read_jsonl
