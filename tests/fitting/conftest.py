"""Event logs the fitting tests share: children drawn from a model's own T and O."""

from __future__ import annotations

import numpy as np
import pytest

from atpomdp.domain import load_params
from atpomdp.fitting.sequences import ChildSequences, sequences_from_events
from atpomdp.fitting.simulate import simulate_model_children
from atpomdp.tutoring.events import Event


@pytest.fixture(scope="session")
def variant_events() -> list[Event]:
    """400 children of the ``variant`` preset, 5 sessions of 20 attempts."""
    return simulate_model_children(load_params("variant"), 400, np.random.default_rng(12))


@pytest.fixture(scope="session")
def variant_sequences(variant_events) -> ChildSequences:
    return sequences_from_events(variant_events, load_params("paper"))
