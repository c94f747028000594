"""Fixtures of the refinement tests (their scenes: :mod:`_refine_scenes`)."""

import pytest

from hoflow.hands import load_hand


@pytest.fixture(scope="session")
def hand():
    return load_hand("builtin", side="right")
