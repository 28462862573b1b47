"""The MDP: move rules, visits, joins/leaves, determinism, the libraries' checkers, batched == single."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test

import sim
from sim.config import Scenario, parse_scenario
from sim.core import SwarmBatch
from sim.env import StrategicCoverageEnv, parallel_env
from sim.grid import Action
from sim.model import SystemModel

RANDOM_SWARM = {"swarm": {"join_prob": 0.2, "leave_prob": 0.15, "min_uavs": 1}}


def core_for(data=None, n=1, slots=None):
    sc = parse_scenario(data or {})
    return SwarmBatch(SystemModel.from_scenario(sc), n, n_slots=slots)


def test_registered_and_checkers_pass():
    assert sim.ENV_ID in gym.registry
    env = gym.make(sim.ENV_ID)
    check_env(env.unwrapped, skip_render_check=True)
    parallel_api_test(parallel_env(), num_cycles=100)
    parallel_api_test(parallel_env(scenario=RANDOM_SWARM), num_cycles=100)


def test_offgrid_and_collision_are_blocked_and_penalised():
    # UAVs 0 and 1 start at (4,0) and (4,1): south is off the grid; UAV 1 west hits UAV 0
    c = core_for({"uav": {"count": 2}})
    c.reset([0])
    start = c.pos.copy()
    r0 = c.move_uav(0, np.array([Action.SOUTH]))
    r1 = c.move_uav(1, np.array([Action.WEST]))
    assert (c.pos == start).all()
    assert r0[0] < 0 and r1[0] < 0
    assert c.blocked_count[0, :2].tolist() == [1, 1]
    # a legal move into a new non-strategic cell: +1 (Algorithm 1), energy share, coverage
    r = c.move_uav(0, np.array([Action.NORTH]))
    w = c.model.scenario.reward
    e = c.energy_j[0, 0]
    assert r[0] == pytest.approx(w.valid - w.energy * e / c.model.energy_ref_j + w.coverage)


def test_hover_and_start_cell_are_not_visits():
    c = core_for({"uav": {"count": 1}})
    c.reset([0])
    c.step(np.zeros((1, c.U), dtype=np.int64))
    assert c.visits.sum() == 0 and c.energy_j.sum() == 0.0  # paper: hover_s = 0
    c.move_uav(0, np.array([Action.NORTH]))
    c.move_uav(0, np.array([Action.SOUTH]))  # back to the start cell: that is a visit
    start = c.model.start_cells[0]
    assert c.visits[0, start] == 1 and c.visits.sum() == 2


def test_strategic_visit_serves_demand_with_reward_omega():
    c = core_for({"uav": {"count": 1, "start_cells": [[2, 1]]}})
    c.reset([0])
    total = c.remaining_total[0]
    r = c.move_uav(0, np.array([Action.WEST]))  # into (2, 0), demand 2
    assert c.remaining_total[0] == total - 1
    w = c.model.scenario.reward
    e = c.energy_j[0, 0]
    assert r[0] == pytest.approx(
        w.valid - w.energy * e / c.model.energy_ref_j + w.strategic / (1 + total - 1)
    )
    assert c.energy_strategic_j[0, 0] == pytest.approx(e) and c.energy_non_strategic_j[0, 0] == 0


def test_time_budget_blocks_moves():
    c = core_for({"uav": {"count": 1}, "mission": {"t_max_s": 12.0}})
    c.reset([0])
    assert c.move_uav(0, np.array([Action.NORTH]))[0] > 0  # 8.8 s + D_data fits
    before = c.pos.copy()
    assert c.move_uav(0, np.array([Action.NORTH]))[0] < 0  # a second one would exceed 12 s
    assert (c.pos == before).all()
    _, res = c.step(np.zeros((1, c.U), dtype=np.int64))
    assert res.terminated[0]  # no UAV can move any more


def test_rate_constraint_blocks_cells():
    # a 1 GHz-wide minimum rate no device can reach
    c = core_for({"channel": {"min_rate_bps": 1e9}, "uav": {"count": 1}})
    assert not c.model.cell_rate_ok.any()
    c.reset([0])
    assert c.move_uav(0, np.array([Action.NORTH]))[0] < 0 and c.visits.sum() == 0


def test_schedule_4_5_3():
    c = core_for({"swarm": {"schedule": [{"slot": 2, "join": 1}, {"slot": 4, "leave": 2}]}})
    c.reset([0])
    counts = [int(c.active[0].sum())]
    for _ in range(5):
        _, res = c.step(np.zeros((1, c.U), dtype=np.int64))
        counts.append(int(c.active[0].sum()))
    assert counts == [4, 4, 5, 5, 3, 3]


def test_low_battery_leaves_to_recharge():
    c = core_for({"uav": {"count": 2, "battery_j": 4_000.0, "low_battery_fraction": 0.5}})
    c.reset([0])
    _, res = c.step(np.array([[Action.NORTH, Action.NORTH] + [0] * (c.U - 2)]))
    assert res.left[0, :2].all() and not c.active[0].any()
    assert (c.pos[0, :2] == -1).all() and c.occupancy.sum() == 0


def _check_invariants(c, prev_energy):
    for b in range(c.B):
        p = c.pos[b][c.active[b]]
        assert len(set(p.tolist())) == len(p), "two UAVs in one cell"
        assert ((p >= 0) & (p < c.n_cells)).all()
        assert (c.pos[b][~c.active[b]] == -1).all()
        occ = np.bincount(p, minlength=c.n_cells)
        assert (occ == c.occupancy[b]).all(), "occupancy out of sync: a UAV lost or duplicated"
    assert (c.energy_j >= prev_energy - 1e-9).all(), "energy decreased"


def test_join_leave_invariants_random():
    c = core_for(RANDOM_SWARM, n=16)
    c.reset(list(range(16)))
    rng = np.random.default_rng(1)
    seen_join = seen_leave = False
    for _ in range(c.M):
        prev = c.energy_j.copy()
        _, res = c.step(rng.integers(0, 5, (c.B, c.U)))
        seen_join |= res.joined.any()
        seen_leave |= res.left.any()
        _check_invariants(c, prev)
        assert (c.active.sum(axis=1)[~c.done] >= 1).all()
    assert seen_join and seen_leave


def _run_parallel(seed, actions):
    env = parallel_env(scenario=RANDOM_SWARM, n_uav=5)
    env.reset(seed=seed)
    trace = []
    for t in range(len(actions)):
        if not env.agents:
            break
        obs, rew, term, trunc, _ = env.step({a: int(actions[t, int(a[4:])]) for a in env.agents})
        trace.append((sorted(rew.items()), {k: v.tobytes() for k, v in obs.items()}))
    return trace, env.metrics()


def test_determinism_same_seed_same_everything():
    acts = np.random.default_rng(3).integers(0, 5, (30, 8))
    a, b = _run_parallel(7, acts), _run_parallel(7, acts)
    assert a == b
    c = _run_parallel(8, acts)
    assert c != a  # the seed drives the random joins/leaves


def test_batched_equals_single():
    B = 6
    seeds = [11 + b for b in range(B)]
    sc = parse_scenario(RANDOM_SWARM).with_uavs(5)
    batch = SwarmBatch(SystemModel.from_scenario(sc), B)
    batch.reset(seeds)
    singles = [parallel_env(scenario=sc) for _ in range(B)]
    for env, s in zip(singles, seeds, strict=True):
        env.reset(seed=s)
    rng = np.random.default_rng(0)
    for _ in range(sc.mission.slots):
        acts = rng.integers(0, 5, (B, batch.U))
        rb, _ = batch.step(acts)
        ob = batch.observe()
        for b, env in enumerate(singles):
            if not env.agents:
                continue
            agents = list(env.agents)
            obs, rew, _, _, _ = env.step({a: int(acts[b, int(a[4:])]) for a in agents})
            for a in agents:
                assert rew[a] == pytest.approx(rb[b, int(a[4:])], abs=1e-12)
            for a, o in obs.items():
                np.testing.assert_array_equal(o, ob[b, int(a[4:])])
    for b, env in enumerate(singles):
        mb = {k: float(v[b]) for k, v in batch.metrics().items()}
        assert mb == pytest.approx(env.metrics())


def test_gym_env_is_the_same_mdp_as_parallel():
    acts = np.random.default_rng(5).integers(0, 5, (24, 8))
    penv = parallel_env(n_uav=4)
    penv.reset(seed=0)
    p_total = 0.0
    for t in range(24):
        if not penv.agents:
            break
        _, rew, _, _, _ = penv.step({a: int(acts[t, int(a[4:])]) for a in penv.agents})
        p_total += sum(rew.values())
    genv = StrategicCoverageEnv(n_uav=4)
    genv.reset(seed=0)
    g_total, done = 0.0, False
    t = 0
    while not done:
        u = genv.acting_uav
        _, r, te, tr, info = genv.step(int(acts[t, u]))
        g_total += r
        done = te or tr
        if u == 3 or done:
            t += 1
    assert g_total == pytest.approx(p_total)
    assert genv.metrics() == pytest.approx(penv.metrics())


def test_observation_shape_fixed_whatever_the_swarm():
    shapes = set()
    for n in (1, 3, 7):
        env = StrategicCoverageEnv(scenario=Scenario().with_uavs(n))
        obs, _ = env.reset(seed=0)
        shapes.add(obs.shape)
        assert env.observation_space.contains(obs)
    assert shapes == {(7, 5, 5)}


def test_clone_is_an_independent_copy():
    c = core_for(RANDOM_SWARM, n=3)
    c.reset([1, 2, 3])
    c.step(np.ones((3, c.U), dtype=np.int64))
    k = c.clone([2, 0])
    for name in c.state_fields:
        np.testing.assert_array_equal(getattr(k, name), getattr(c, name)[[2, 0]])
    acts = np.random.default_rng(0).integers(0, 5, (3, c.U))
    r_orig, _ = c.step(acts)
    r_clone, _ = k.step(acts[[2, 0]])
    np.testing.assert_allclose(r_clone, r_orig[[2, 0]])  # same future, same generators
    k.step(acts[[2, 0]])
    assert not np.array_equal(k.slot, c.slot[[2, 0]])  # and stepping the copy leaves the original


def test_early_end_pays_the_hovers_left():
    # T_max leaves one move: the frame ends after slot 1, 23 slots early
    c = core_for({"uav": {"count": 1}, "mission": {"t_max_s": 12.0}})
    c.reset([0])
    moves = np.zeros((1, c.U), dtype=np.int64)
    moves[0, 0] = Action.NORTH
    r, res = c.step(moves)
    assert res.terminated[0]
    w = c.model.scenario.reward
    unmet = c.remaining_total[0]
    assert res.terminal_reward[0, 0] == pytest.approx((c.M - 1) * w.valid - w.unmet_demand * unmet)
    # the same frame flown out to M slots of hovers returns the same
    d = core_for({"uav": {"count": 1}, "mission": {"t_max_s": 12.0}})
    d.reset([0])
    total = d.move_uav(0, np.array([Action.NORTH]))[0]
    for _ in range(c.M - 1):
        total += d.move_uav(0, np.array([Action.HOVER]))[0]
    assert r[0, 0] == pytest.approx(total - w.unmet_demand * unmet)


def test_action_masks_follow_the_moves_made_earlier_in_the_slot():
    # UAVs 0 and 1 start at (4,0) and (4,1): UAV 0 may not go south (off the grid) and
    # UAV 1 may not go west (held by UAV 0) -- until UAV 0 has moved north out of (4,0)
    env = StrategicCoverageEnv(n_uav=2)
    env.reset(seed=0)
    m0 = env.action_masks()
    assert m0.dtype == bool and m0.shape == (5,)
    assert m0[Action.HOVER] and not m0[Action.SOUTH] and m0[Action.NORTH]
    _, _, _, _, info = env.step(int(Action.NORTH))
    assert env.acting_uav == 1
    m1 = env.action_masks()
    assert m1[Action.WEST], "the cell UAV 0 left in this slot is free again"
    assert (info["action_mask"] == m1).all()
    # a masked move is never blocked: fly random legal moves for a whole frame
    rng = np.random.default_rng(3)
    env.reset(seed=1)
    done = False
    while not done:
        legal = np.flatnonzero(env.action_masks())
        _, _, term, trunc, _ = env.step(int(rng.choice(legal)))
        done = term or trunc
    assert env.metrics()["blocked_moves"] == 0


def test_rgb_array_render():
    env = StrategicCoverageEnv(n_uav=3, render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    assert img.shape == (5 * 16, 5 * 16, 3) and img.dtype == np.uint8
    # a UAV's cell is red, a strategic cell with unmet demand amber
    r, c = divmod(int(env.core.pos[0, 0]), 5)
    assert tuple(img[r * 16 + 8, c * 16 + 8]) == (210, 40, 40)
    assert tuple(img[1 * 16 + 8, 3 * 16 + 8]) == (245, 170, 30)
    with pytest.raises(ValueError):
        StrategicCoverageEnv(render_mode="bogus")


# ---- issue 13 §5: the Gymnasium env as RL users expect ------------------------------------------


def _fly(env, seed, n_steps=40):
    """Observations, rewards and masks of ``n_steps`` steps from ``reset(seed=seed)``, each
    step the first legal move after hover (a fixed policy: only the env decides the trace)."""
    obs, info = env.reset(seed=seed)
    trace = [obs.tobytes(), info["action_mask"].tobytes()]
    for _ in range(n_steps):
        legal = np.flatnonzero(info["action_mask"])
        obs, r, term, trunc, info = env.step(int(legal[1] if len(legal) > 1 else legal[0]))
        trace += [obs.tobytes(), float(r), info["action_mask"].tobytes()]
        if term or trunc:
            break
    return trace


def test_registered_spec_has_the_frame_bound():
    spec = gym.spec(sim.ENV_ID)
    sc = Scenario()
    assert (
        spec.max_episode_steps == sim.PAPER_MAX_EPISODE_STEPS == sc.mission.slots * sc.uav.max_count
    )
    env = gym.make(sim.ENV_ID)
    assert env.spec.max_episode_steps == env.unwrapped.max_frame_steps == 192
    assert env.unwrapped.random_layout is True


def test_check_env_without_warnings(capsys):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any warning of the checker fails the test
        check_env(gym.make(sim.ENV_ID).unwrapped)  # also makes one env per render mode
        check_env(StrategicCoverageEnv(scenario=RANDOM_SWARM), skip_render_check=True)
    assert "slot 0/24" in capsys.readouterr().out  # the human-mode env printed its first frame


def test_seed_changes_the_episode_and_same_seed_repeats_it():
    env = gym.make(sim.ENV_ID)
    a42, a43 = _fly(env, 42), _fly(env, 43)
    assert a42[0] != a43[0], "reset(seed=42) and reset(seed=43) give the same observation"
    assert a42 != a43
    assert _fly(env, 42) == a42  # the same seed, the same episode, step by step
    u = env.unwrapped
    env.reset(seed=42)
    sc42, starts42 = u.episode_scenario, u.core.pos[0, : u.core.U].copy()
    env.reset(seed=43)
    assert u.episode_scenario.seed != sc42.seed  # the device placement was drawn ...
    assert u.episode_scenario.uav.start_cells != sc42.uav.start_cells  # ... and the launch cells
    assert not np.array_equal(u.core.pos[0, : u.core.U], starts42)
    # launch cells are distinct, allowed and (paper: enough of them) not strategic
    cells = [r * 5 + c for r, c in u.episode_scenario.uav.start_cells]
    assert len(set(cells)) == len(cells) == 8
    assert u.model.cell_rate_ok[cells].all() and not u.model.strategic[cells].any()
    # reset() without a seed goes on drawing: another episode again
    env.reset(seed=42)
    o1, _ = env.reset()
    o2, _ = env.reset()
    assert not np.array_equal(o1, o2)
    # the same in a fresh env: one seed fixes the whole sequence
    env2 = gym.make(sim.ENV_ID)
    env2.reset(seed=42)
    assert np.array_equal(env2.reset()[0], o1)


def test_seed_leaves_what_the_scenario_fixes():
    fixed = {
        "uav": {
            "count": 2,
            "start_cells": [[4, 0], [4, 1], [4, 2], [4, 3], [4, 4], [3, 0], [3, 1], [3, 2]],
        },
        "devices": {"positions_m": [[44.0, 44.0], [132.0, 44.0]]},
    }
    env = StrategicCoverageEnv(scenario=fixed, random_layout=True)
    assert _fly(env, 42) == _fly(env, 43)  # nothing left to draw
    # the class's default keeps the scenario's layout (what planner/ trains on)
    plain = StrategicCoverageEnv()
    assert _fly(plain, 42) == _fly(plain, 43)
    assert plain.episode_scenario is plain.scenario


def test_human_render_prints_the_frame(capsys):
    env = gym.make(sim.ENV_ID, render_mode="human")
    env.reset(seed=0)
    first = capsys.readouterr().out
    assert first.count("slot 0/24") == 1 and "U0" in first
    assert env.render() is None
    capsys.readouterr()
    for _ in range(env.unwrapped.core.active[0].sum()):
        env.step(0)
    out = capsys.readouterr().out
    assert "slot 1/24" in out  # one frame per step, the last after the slot closed


def test_larger_scenario_needs_its_own_time_limit():
    big = {
        "grid": {"rows": 8, "cols": 8},
        "area": {"width_m": 704, "height_m": 704},
        "mission": {"slots": 40},
    }
    bound = StrategicCoverageEnv(scenario=big).max_frame_steps
    assert bound == 40 * 8
    env = gym.make(sim.ENV_ID, scenario=big, max_episode_steps=bound)
    env.reset(seed=0)
    steps, done = 0, False
    while not done:
        _, _, term, trunc, _ = env.step(0)  # hovering: the frame runs all M slots
        steps, done = steps + 1, term or trunc
    assert env.unwrapped.core.slot[0] == 40 and steps <= bound


def _api_warnings(env) -> set[str]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        parallel_api_test(env, num_cycles=100)
    return {str(w.message) for w in caught}


def test_parallel_env_seeding_and_api():
    only = {"No agents present but not all possible_agents are terminated or truncated"}
    assert _api_warnings(parallel_env()) <= only
    assert _api_warnings(parallel_env(random_layout=True)) <= only
    penv = parallel_env(random_layout=True)

    def first(seed):
        obs, _ = penv.reset(seed=seed)
        return {a: o.tobytes() for a, o in obs.items()}

    assert first(42) != first(43)
    assert first(42) == first(42)
