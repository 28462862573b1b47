"""``SystemModel.cached``: one read-only model per scenario, equal to a fresh build."""

from __future__ import annotations


def test_the_cached_model_is_shared_and_read_only():
    import numpy as np
    import pytest

    from sim.config import Scenario
    from sim.model import SystemModel

    sc = Scenario()
    m = SystemModel.cached(sc)
    assert SystemModel.cached(Scenario()) is m  # equal scenarios share one model
    fresh = SystemModel.from_scenario(sc)
    assert np.array_equal(m.cell_data_s, fresh.cell_data_s) and m.energy_ref_j == fresh.energy_ref_j
    with pytest.raises(ValueError):
        m.demand[0] = 99  # a write through a shared model would leak into every user
    other = SystemModel.cached(sc.model_copy(update={"seed": sc.seed + 1}))
    assert other is not m
