"""Fixtures shared by the library's tests."""

from __future__ import annotations

import pytest

from ccalib.envs import sim_lunarlander


@pytest.fixture
def vector_envs(monkeypatch: pytest.MonkeyPatch) -> list[sim_lunarlander.LanderPool]:
    """Every pool of sub-envs the LunarLander simulator builds during the test, in order."""
    made: list[sim_lunarlander.LanderPool] = []

    class Recording(sim_lunarlander.LanderPool):
        def __init__(self, *args, **kwargs) -> None:
            super().__init__(*args, **kwargs)
            made.append(self)

    monkeypatch.setattr(sim_lunarlander, "LanderPool", Recording)
    return made
