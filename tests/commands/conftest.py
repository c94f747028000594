"""Fixtures shared by the command tests."""

import pytest

from fixtures.bad_inputs import FakePipe


@pytest.fixture
def fake(monkeypatch):
    """A stand-in model (:class:`fixtures.bad_inputs.FakePipe`) that ``Pipeline.from_pretrained``
    returns instead of loading a checkpoint."""
    from hoflow.pipeline import Pipeline

    pipe = FakePipe()
    monkeypatch.setattr(Pipeline, "from_pretrained", classmethod(lambda cls, *a, **k: pipe))
    return pipe
