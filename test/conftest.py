"""Shared test helpers: where the recorded ground truth lives.

The fixture files live in test/fixtures (recorded outputs of the reference tokenizer and of
POGEMA; test/fixtures/README.md says where they come from). Nothing here reads outside the
repository.
"""
import json
from functools import lru_cache
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FIXTURES = REPO / "test" / "fixtures"


@lru_cache(maxsize=None)
def _read_jsonl(name: str) -> tuple:
    path = FIXTURES / name
    if not path.exists():
        pytest.fail(f"fixture file {path} is missing from the checkout")
    with open(path) as f:
        return tuple(json.loads(line) for line in f)


@pytest.fixture(scope="session")
def load_fixture():
    """load_fixture('pogema_soft_steps.jsonl') -> tuple of case dicts (cached, do not mutate)."""
    return _read_jsonl
