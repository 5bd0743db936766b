"""Closed-loop runner on the real insertion_usb environment and held-out pairs, and the
latent prediction error versus rollout horizon."""
from __future__ import annotations

import dataclasses
import json
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from cw_server import make_env
from cw_server.data.pairs import goal_observation, load_pairs
from cw_server.eval.records import EpisodeRecord
from cw_server.eval.runner import run_pair, run_pairs, run_pairs_parallel
from cw_server.planning.cem import CEMConfig, CEMPlanner
from cw_server.planning.prediction_error import latent_prediction_error, prediction_error_from_arrays
from cw_server.sim.state import SimState
from cw_server.tasks.success import pose_errors
from tests.planning.test_cem import GAIN, PointModel

TASK = "insertion_usb"
SMALL = CEMConfig(samples=24, elites=4, iterations=2, seed=5)


class CentroidModel:
    """A hand-written world model of the point cloud: z = centroid of the XYZ points,
    z' = z + 0.01 a[:3] (the arm moves 1 cm per action unit). Crude — the centroid follows
    the arm only in part — but a real model of the observation, exact row by row (so a
    batch equals its rows bit for bit). It drives the runner; it is not meant to solve pairs."""

    def __init__(self) -> None:
        self.config = SimpleNamespace(modalities=("pointcloud",), action_dim=6)
        self.encode_calls = 0

    def encode(self, obs):
        self.encode_calls += 1
        points = obs["pointcloud"].double()
        return torch.stack([cloud[:, :3].mean(dim=0) for cloud in points]).float()

    def rollout(self, z0, actions):
        return z0[:, None] + 0.01 * torch.cumsum(actions[..., :3], dim=1)

    def planning_latent(self, z):
        return z


class ReplayPlanner:
    """Planner test double: replays the pair's held-out actions (which reach the goal)."""

    def __init__(self, pair) -> None:
        self.pair, self.t = pair, 0
        self.goals, self.streams, self.observations = [], [], []
        self.last_result = None

    def reset(self, goal_obs, *, stream=0):
        self.goals.append(goal_obs)
        self.streams.append(stream)
        self.t = 0

    def plan(self, obs):
        self.observations.append(obs)
        action = self.pair.actions[self.t] if self.t < self.pair.offset else np.zeros(6, np.float32)
        self.t += 1
        self.last_result = SimpleNamespace(cost=np.zeros(1))
        return action


@pytest.fixture(scope="module")
def pairs():
    return load_pairs(TASK)


@pytest.fixture
def env():
    env = make_env(TASK, modalities=("pointcloud",))
    yield env
    env.close()


def trajectory(record: EpisodeRecord) -> tuple:
    return record.steps, record.success, record.actions, record.costs, record.errors, record.final_errors


def test_run_pair_records_a_closed_loop_episode(env, pairs):
    pair = pairs[0]
    assert (pair.offset, pair.budget) == (12, 15)
    model = CentroidModel()
    record = run_pair(env, CEMPlanner(model, SMALL), pair, threads=1)

    assert (record.task_id, record.row, record.offset, record.budget) == (TASK, 0, 12, 15)
    assert 1 <= record.steps <= pair.budget and (record.success or record.steps == pair.budget)
    assert len(record.costs) == len(record.errors) == len(record.plan_ms) == len(record.actions) == record.steps
    assert model.encode_calls == 1 + record.steps  # the goal once, then each observation once
    assert all(len(a) == 6 and max(map(abs, a)) <= 1 for a in record.actions)
    assert all(ms > 0 for ms in record.plan_ms) and record.goal_ms > 0
    assert all(c >= 0 for c in record.costs)
    initial = pose_errors(SimState.from_vector(pair.initial_state, like=env.get_state()), pair.goal).as_dict()
    assert record.initial_errors == pytest.approx(initial, abs=1e-6)
    assert record.final_errors == record.errors[-1]
    assert set(record.final_errors) == {"object_position_m", "object_orientation_deg", "ee_position_m",
                                        "ee_orientation_deg"}
    assert record.success == (record.final_errors["object_position_m"] < 0.01
                              and record.final_errors["ee_position_m"] < 0.01
                              and record.final_errors["object_orientation_deg"] < 15
                              and record.final_errors["ee_orientation_deg"] < 15)
    data = json.loads(json.dumps(record.to_dict()))
    assert data["steps"] == record.steps and data["plan_ms_median"] > 0 and len(data["errors"]) == record.steps

    # the recorded actions are what was executed: replaying them gives the recorded errors
    env.reset(options={"state": SimState.from_vector(pair.initial_state, like=env.get_state()), "goal": pair.goal})
    for action, errors in zip(record.actions, record.errors, strict=True):
        info = env.step(np.asarray(action, np.float32))[-1]
        assert info["errors"] == errors
    # and the episode is reproducible: reset re-seeds the planner from the pair index
    assert trajectory(run_pair(env, CEMPlanner(CentroidModel(), SMALL), pair)) == trajectory(record)


def test_runner_renders_the_goal_restores_the_start_and_stops_at_success(env, pairs):
    fresh = make_env(TASK, modalities=("pointcloud",))
    try:
        for index in (0, 1, 100):
            pair = pairs[index]
            planner = ReplayPlanner(pair)
            record = run_pair(env, planner, pair)
            assert planner.streams == [index]
            goal = goal_observation(fresh, pair)
            assert np.array_equal(planner.goals[0]["pointcloud"], goal["pointcloud"])
            start, _ = fresh.reset(options={"state": SimState.from_vector(pair.initial_state, like=fresh.get_state())})
            assert np.array_equal(planner.observations[0]["pointcloud"], start["pointcloud"])
            # the held-out actions reach the goal within the offset: the runner stops there
            assert record.success and record.steps <= pair.offset < pair.budget
            assert len(planner.observations) == record.steps
            assert record.final_errors["object_position_m"] < 0.01 and record.final_errors["ee_position_m"] < 0.01
            assert not any(pose_errors_ok(e) for e in record.errors[:-1])
    finally:
        fresh.close()


def pose_errors_ok(errors: dict) -> bool:
    return (errors["object_position_m"] < 0.01 and errors["ee_position_m"] < 0.01
            and errors["object_orientation_deg"] < 15 and errors["ee_orientation_deg"] < 15)


def test_parallel_runner_equals_sequential(pairs):
    chosen = [pairs[0], pairs[100], pairs[1]]  # budgets 15, 30, 15: lockstep with an env finishing early
    assert [p.budget for p in chosen] == [15, 30, 15]
    envs = [make_env(TASK, modalities=("pointcloud",)) for _ in range(2)]
    try:
        sequential = run_pairs(envs[0], CEMPlanner(CentroidModel(), SMALL), chosen)
        seen = []
        parallel = run_pairs_parallel(envs, CEMPlanner(CentroidModel(), SMALL), chosen, on_record=seen.append)
    finally:
        for e in envs:
            e.close()
    assert [r.row for r in parallel] == [0, 100, 1]
    assert sorted(map(id, seen)) == sorted(map(id, parallel))  # each record reported once, as its episode ends
    assert [r.steps for r in parallel] == [r.steps for r in sequential]
    for one, other in zip(sequential, parallel, strict=True):
        assert trajectory(one) == trajectory(other)
        assert one.initial_errors == other.initial_errors


def test_run_pair_with_a_tiny_world_model(env, pairs):
    world_model = pytest.importorskip("cw_server.model.world_model")
    from cw_server.model.config import ModelConfig

    torch.manual_seed(0)
    config = ModelConfig(visual="pointcloud", tactile="force_field", action_dim=6, latent_dim=16, taxel_dim=8,
                         pointnet_widths=(8, 16, 16, 16), idm_hidden=16)
    model = world_model.WorldModel(config)
    pair = dataclasses.replace(pairs[0], budget=3)
    tactile_env = make_env(TASK, modalities=config.modalities)
    try:
        record = run_pair(tactile_env, CEMPlanner(model, CEMConfig(samples=16, elites=4, iterations=2)), pair,
                          threads=1)
    finally:
        tactile_env.close()
    assert record.budget == 3 and record.steps == 3 and not record.success  # a random model is no planner
    assert len(record.costs) == len(record.errors) == len(record.actions) == 3
    assert all(np.isfinite(record.costs)) and all(len(a) == 6 for a in record.actions)
    json.dumps(record.to_dict())


# -- latent prediction error versus rollout horizon -------------------------------------------

def point_episode(frames: int = 40, dim: int = 3, seed: int = 0) -> dict[str, np.ndarray]:
    """A recorded episode of the point: frame t before action t, dataset layout."""
    rng = np.random.default_rng(seed)
    steps = np.arange(frames)[:, None]
    actions = (0.5 + 0.3 * np.sin(0.3 * steps + rng.uniform(0, 6, dim))).astype(np.float32)  # positive drift
    positions = np.zeros((frames, dim), np.float32)
    for t in range(1, frames):
        positions[t] = positions[t - 1] + GAIN * actions[t - 1]
    return {"position": positions, "action": actions, "state": rng.normal(size=(frames, 5))}


def test_prediction_error_true_actions_zero_controls_grow_with_horizon():
    model = PointModel(dim=3)
    episode = point_episode()
    result = latent_prediction_error(model, episode, horizon=6, seed=0)
    assert result.horizon == 6 and result.windows == 40 - 6
    assert set(result.mse) == {"true", "zero", "random"} and all(v.shape == (6,) for v in result.mse.values())
    assert np.all(result.mse["true"] < 1e-10)
    for kind in ("zero", "random"):
        assert np.all(result.mse[kind] > 1e-5) and np.all(np.diff(result.mse[kind]) > 0)
    # zero actions: the prediction misses exactly the displacement, ||0.05 sum a||^2 / D
    actions, k = episode["action"], 3
    expected = np.mean([np.mean((0.05 * actions[s : s + k].sum(0)) ** 2) for s in range(34)])
    assert result.mse["zero"][k - 1] == pytest.approx(expected, rel=1e-4)

    assert latent_prediction_error(model, episode, horizon=6, seed=0).to_dict() == result.to_dict()  # seeded
    assert not np.array_equal(latent_prediction_error(model, episode, horizon=6, seed=1).mse["random"],
                              result.mse["random"])
    two = latent_prediction_error(model, [episode, point_episode(seed=1)], horizon=6, stride=2)
    assert two.windows == 2 * 17
    arrays = prediction_error_from_arrays(model, {"position": episode["position"][:10]}, episode["action"][:9],
                                          horizon=4)
    assert arrays.windows == 6 and np.all(arrays.mse["true"] < 1e-10)
    full = latent_prediction_error(model, episode, horizon=6, seed=0, space="full")  # z is all planning latent here
    assert all(np.array_equal(full.mse[k], result.mse[k]) for k in result.mse)
    json.dumps(result.to_dict())
    with pytest.raises(ValueError):
        latent_prediction_error(model, point_episode(frames=6), horizon=6)
