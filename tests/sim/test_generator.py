"""The scenario generator: deterministic, valid, within its documented ranges; the seed policy."""

import json
from collections import Counter

import numpy as np
import pytest
import yaml

from sim.config import ENVIRONMENT_PRESETS, scenario_problems
from sim.core import SwarmBatch
from sim.errors import SwarmplanError
from sim.generator import (
    CELL_SIZE_M,
    EVAL_SEED_BASE,
    EXACT_MAX_SIZE,
    GeneratorError,
    ReservedSeedError,
    _hops_from,
    check_training_seed,
    eval_seeds,
    generate_scenario,
    training_seeds,
    unreachable_cells,
)
from sim.model import SystemModel

SEEDS = list(range(120)) + eval_seeds(40)


@pytest.fixture(scope="module")
def generated():
    return [generate_scenario(s) for s in SEEDS]


def test_same_seed_same_scenario_and_seeds_differ():
    assert generate_scenario(11) == generate_scenario(11)
    assert generate_scenario(11).model_dump() == generate_scenario(11).model_dump()
    assert generate_scenario(11) != generate_scenario(12)
    assert generate_scenario(EVAL_SEED_BASE).name == f"gen-{EVAL_SEED_BASE}"


def test_every_scenario_is_valid_as_a_file(generated, tmp_path):
    for sc in generated[:40]:
        path = tmp_path / f"{sc.name}.yaml"
        path.write_text(yaml.safe_dump(json.loads(sc.model_dump_json())))
        assert scenario_problems(path) == [], sc.name


def test_documented_ranges(generated):
    envs = Counter()
    for sc in generated:
        r, c = sc.grid.rows, sc.grid.cols
        assert 4 <= r <= 12 and 4 <= c <= 12
        assert sc.cell_size_m == pytest.approx((CELL_SIZE_M, CELL_SIZE_M))
        assert 3 <= sc.uav.count <= 12
        assert r * c * sc.mission.slots * sc.uav.max_count <= EXACT_MAX_SIZE  # exact can try it
        assert 1 <= len(sc.strategic) <= 6
        assert all(1 <= s.demand <= 5 for s in sc.strategic)
        assert sc.mission.slots == r + c + 14
        assert sc.swarm.join_prob == 0 and sc.swarm.leave_prob == 0
        joins = sum(ev.join for ev in sc.swarm.schedule)
        assert sc.uav.max_count == sc.uav.count + joins
        active = sc.uav.count
        for ev in sorted(sc.swarm.schedule, key=lambda e: e.slot):
            assert 1 <= ev.slot <= sc.mission.slots - 2
            active += ev.join - ev.leave
            assert active >= max(1, sc.uav.count - 2)
        envs[sc.channel.environment] += 1
    assert set(envs) == set(ENVIRONMENT_PRESETS)
    # the schedule and the sizes actually vary
    assert sum(bool(sc.swarm.schedule) for sc in generated) > len(generated) // 3
    assert len({(sc.grid.rows, sc.grid.cols) for sc in generated}) > 30
    assert {sc.uav.count for sc in generated} == set(range(3, 13))
    assert max(sc.grid.rows * sc.grid.cols for sc in generated) == 144


def test_unreachable_cells_spare_strategic_and_launch_cells(generated):
    n_with = 0
    for sc in generated:
        model = SystemModel.from_scenario(sc)
        assert model.altitude_ok  # eq. (7) never binds: it would forbid every cell
        bad = set(unreachable_cells(model))
        n_with += bool(bad)
        strategic = {tuple(s.cell) for s in sc.strategic}
        assert not bad & strategic, sc.name
        assert not bad & set(sc.start_cells()), sc.name
        if bad:
            assert sc.channel.min_rate_bps is not None
        launch = [r * sc.grid.cols + c for r, c in sc.start_cells()]
        hops = _hops_from(launch, model.cell_rate_ok, model.rows, model.cols)
        assert all(hops[k] >= 0 for k in model.strategic_cells), sc.name
    assert n_with > len(generated) // 2


def test_core_never_enters_an_unreachable_cell(generated):
    rng = np.random.default_rng(0)
    for sc in generated[:25]:
        model = SystemModel.from_scenario(sc)
        bad = ~model.cell_rate_ok
        core = SwarmBatch(model, 4)
        core.reset([0, 1, 2, 3])
        for _ in range(sc.mission.slots):
            _, res = core.step(rng.integers(0, 5, size=(4, core.U)))
            held = core.pos[core.active]
            assert not bad[held].any(), sc.name
            if (res.terminated | res.truncated).all():
                break


def test_options_narrow_the_draw():
    small = [generate_scenario(s, side=(4, 5), uavs=(3, 4), max_events=0) for s in range(20)]
    assert all(4 <= sc.grid.rows <= 5 and 3 <= sc.uav.count <= 4 for sc in small)
    assert all(not sc.swarm.schedule for sc in small)
    big = [generate_scenario(s, side=(12, 12), uavs=(12, 12), max_size=None) for s in range(3)]
    assert all(sc.uav.count == 12 for sc in big)
    flat = [generate_scenario(s, unreachable=False, environments=["suburban"]) for s in range(10)]
    assert all(not unreachable_cells(SystemModel.from_scenario(sc)) for sc in flat)
    assert {sc.channel.environment for sc in flat} == {"suburban"}


@pytest.mark.parametrize(
    "kwargs",
    [
        {"side": (5, 4)},
        {"side": (1, 4)},
        {"uavs": (0, 3)},
        {"environments": ["moon"]},
        {"max_events": 99},
    ],
)
def test_bad_options_name_the_option(kwargs):
    with pytest.raises(GeneratorError, match=next(iter(kwargs))):
        generate_scenario(0, **kwargs)


def test_seed_policy():
    assert check_training_seed(0) == 0
    assert check_training_seed(EVAL_SEED_BASE - 1) == EVAL_SEED_BASE - 1
    with pytest.raises(ReservedSeedError, match="reserved for evaluation") as err:
        check_training_seed(EVAL_SEED_BASE)
    assert isinstance(err.value, SwarmplanError) and err.value.seed == EVAL_SEED_BASE
    with pytest.raises(ReservedSeedError):
        check_training_seed(EVAL_SEED_BASE + 123)
    with pytest.raises(GeneratorError):
        check_training_seed(-1)
    assert training_seeds(3, start=5) == [5, 6, 7]
    with pytest.raises(ReservedSeedError):
        training_seeds(10, start=EVAL_SEED_BASE - 5)
    assert eval_seeds(3, start=2) == [EVAL_SEED_BASE + 2, EVAL_SEED_BASE + 3, EVAL_SEED_BASE + 4]
    assert not set(training_seeds(100)) & set(eval_seeds(100))
