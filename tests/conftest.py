"""Shared test fixtures: small, fast, seeded model configs. Nothing here downloads."""
from __future__ import annotations

import os

import pytest

from support import small_config

# Nothing may wait on a model hub: there is no network.
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")


@pytest.fixture
def make_config():
    """small_config as a fixture: make_config(num_hands=2, d_model=16, ...)."""
    return small_config
