"""Fixtures shared by the library's tests."""

from __future__ import annotations

import pytest
from gymnasium.vector import SyncVectorEnv

from ccalib.envs import sim_lunarlander


@pytest.fixture
def vector_envs(monkeypatch: pytest.MonkeyPatch) -> list[SyncVectorEnv]:
    """Every SyncVectorEnv the LunarLander simulator builds during the test, in order."""
    made: list[SyncVectorEnv] = []

    class Recording(SyncVectorEnv):
        def __init__(self, *args, **kwargs) -> None:
            super().__init__(*args, **kwargs)
            made.append(self)

    monkeypatch.setattr(sim_lunarlander, "SyncVectorEnv", Recording)
    return made
