"""Shared test fixtures: small, fast, seeded model configs. Nothing here downloads."""
from __future__ import annotations

import os

import pytest

from data_fixtures import FPHA_ARGS, H2O_ARGS, make_tree
from support import small_config

# Nothing may wait on a model hub: there is no network.
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")


@pytest.fixture
def make_config():
    """small_config as a fixture: make_config(num_hands=2, d_model=16, ...)."""
    return small_config


@pytest.fixture(scope="module")
def fpha_tree(tmp_path_factory):
    """The small FPHA-layout tree of data_fixtures.FPHA_ARGS (generated once per session)."""
    return make_tree(tmp_path_factory, "fpha", **FPHA_ARGS)


@pytest.fixture(scope="module")
def h2o_tree(tmp_path_factory):
    """The small H2O-layout tree of data_fixtures.H2O_ARGS."""
    return make_tree(tmp_path_factory, "h2o", **H2O_ARGS)
