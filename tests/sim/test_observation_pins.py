"""Every observation stays bit-identical: sha256 pins of all six modalities (issue 21).

The benchmark version fixes what an observation is, so a speed-up of the observation code
(`cw_server.sim.observations`, `pointcloud`, `cameras`, `tactile/`) must reproduce every
array bit for bit. For a few tasks, a seeded reset and seeded action steps (and, for
disassembly_barbed_spike, a grasp the expert made, restored from its state so both pads
press), the sha256 of each observation array is compared with the pins in
observation_pins.json, which the code of benchmark v4 as of issue 21 computed.

The point-cloud-plus-force-field environment must give the same arrays as the all-six one:
an observation never depends on which other modalities are requested.

The pins hold for the platform they were written on (the fixture names it): the
back-projection's matrix product is a BLAS call, whose last bits may differ on another
CPU's kernels. On another CPU the test is skipped rather than failed (package versions
are recorded but do not skip it: a new numpy or pybullet that changes an observation must
fail here). To write new pins (only
with a benchmark version bump): `python -m tests.sim.test_observation_pins --write`.
"""
from __future__ import annotations

import hashlib
import json
import platform
import sys
from pathlib import Path

import numpy as np
import pytest

from cw_client.shared.modalities import ALL_MODALITIES, POINTCLOUD, tactile_force_field_key
from cw_server import make_env
from cw_server.data.demonstration import expert_until_gripped
from cw_server.sim.cameras import render
from cw_server.sim.observations import POINTCLOUD_CAMERA
from cw_server.sim.pointcloud import _farthest_points, _row_positions, sample_pointcloud
from cw_server.tasks.registry import TASKS as ALL_TASKS

PINS = Path(__file__).with_name("observation_pins.json")
TASKS = ("disassembly_barbed_spike", "insertion_usb", "exploration_sorting_dim", "screwing_nut")
SUBSET_TASK = "disassembly_barbed_spike"
SUBSET = (POINTCLOUD, tactile_force_field_key("right"), tactile_force_field_key("left"))
RESET_SEED = 3
STEPS = 2
GRIP = 5.0  # N on both pads


def digest(array: np.ndarray) -> str:
    array = np.ascontiguousarray(array)
    header = f"{array.dtype.str}|{array.shape}|".encode()
    return hashlib.sha256(header + array.tobytes()).hexdigest()


def _actions(env, seed: int, grip: bool) -> np.ndarray:
    actions = np.random.default_rng(seed).uniform(-0.5, 0.5, size=(STEPS, env.action_space.shape[0])).round(6)
    if grip and actions.shape[1] == 7:
        actions[:, 6] = 1.0  # the gripper stays closed
    return actions


def _episode(env, reset: dict, grip: bool = False) -> list[dict[str, str]]:
    """Hashes of the reset observation and of STEPS seeded action steps after it."""
    obs, _ = env.reset(**reset)
    observations = [obs]
    for action in _actions(env, RESET_SEED, grip):
        observations.append(env.step(action)[0])
    return [{key: digest(o[key]) for key in env.modalities} for o in observations]


def _grasp_state(task_id: str):
    """The expert's first two-pad grasp, found without observations (fast)."""
    env = make_env(task_id, seed=RESET_SEED)
    try:
        env.reset()
        expert_until_gripped(env, GRIP)
        return env.get_state()
    finally:
        env.close()


def platform_tag() -> dict[str, str]:
    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import open3d
    import pybullet
    return {"machine": platform.machine(), "cpu": model, "numpy": np.__version__,
            "pybullet": str(pybullet.getAPIVersion()), "open3d": open3d.__version__}


def observation_hashes() -> dict[str, list[dict[str, str]]]:
    cases: dict[str, list[dict[str, str]]] = {}
    for task_id in TASKS:
        env = make_env(task_id, modalities=ALL_MODALITIES)
        try:
            cases[f"{task_id}/reset"] = _episode(env, {"seed": RESET_SEED})
            if task_id == SUBSET_TASK:
                cases[f"{task_id}/grasp"] = _episode(env, {"options": {"state": _grasp_state(task_id)}}, grip=True)
        finally:
            env.close()
    env = make_env(SUBSET_TASK, modalities=SUBSET)
    try:
        cases[f"{SUBSET_TASK}/reset/subset"] = _episode(env, {"seed": RESET_SEED})
    finally:
        env.close()
    return cases


def test_every_observation_matches_its_pin():
    pinned = json.loads(PINS.read_text())
    here = platform_tag()
    if any(pinned["platform"][key] != here[key] for key in ("machine", "cpu")):
        pytest.skip(f"pins written on {pinned['platform']}, this is {here}")
    expected = pinned["cases"]
    actual = observation_hashes()
    assert sorted(actual) == sorted(expected)
    differing = [f"{case} obs {i}: {key}" for case, observations in expected.items()
                 for i, pins in enumerate(observations) for key, pin in pins.items()
                 if actual[case][i].get(key) != pin]
    assert not differing, "observations changed:\n" + "\n".join(differing)


def test_pins_cover_all_six_modalities_in_contact():
    pinned = json.loads(PINS.read_text())["cases"]
    assert all(set(obs) == set(ALL_MODALITIES) for case, observations in pinned.items()
               if not case.endswith("/subset") for obs in observations)
    grasp, reset = pinned[f"{SUBSET_TASK}/grasp"], pinned[f"{SUBSET_TASK}/reset"]
    untouched = reset[0][tactile_force_field_key("right")]
    assert all(obs[tactile_force_field_key("right")] != untouched for obs in grasp), "the grasp presses the pads"
    subset = pinned[f"{SUBSET_TASK}/reset/subset"]
    assert all(s == {key: full[key] for key in SUBSET} for s, full in zip(subset, reset, strict=True))


def test_the_point_cloud_render_leaves_out_only_what_the_crop_cannot_see_in_every_task():
    for task_id in ALL_TASKS:
        env = make_env(task_id, modalities=(POINTCLOUD,))
        try:
            obs, _ = env.reset(seed=RESET_SEED)
            world = env.world
            left_out = env.suite.pointcloud_scenery(world)
            assert {(world.table, -1), (world.room, -1), (world.robot.body, -1)} <= {(h.body, h.link) for h in left_out}
            for step, action in enumerate(_actions(env, 1, grip=False)):
                if step:
                    obs = env.step(action)[0]
                full = render(world.client, POINTCLOUD_CAMERA, env.suite.front_pose, with_depth=True,
                              light_color=world.scene.light_color)
                np.testing.assert_array_equal(obs[POINTCLOUD], sample_pointcloud(full, POINTCLOUD_CAMERA,
                                                                                 env.suite.workspace), task_id)
            again = render(world.client, POINTCLOUD_CAMERA, env.suite.front_pose, with_depth=True,
                           light_color=world.scene.light_color)
            np.testing.assert_array_equal(again.rgb, full.rgb, "colours put back after the render")
        finally:
            env.close()


def test_farthest_points_are_found_by_their_carried_row_numbers_or_by_the_old_search():
    points = np.random.default_rng(0).uniform(-0.1, 0.1, size=(3000, 3))
    import open3d
    picked = np.asarray(open3d.geometry.PointCloud(open3d.utility.Vector3dVector(points))
                        .farthest_point_down_sample(1024, 0).points)
    np.testing.assert_array_equal(_farthest_points(points), _row_positions(points, picked))
    points[7] = points[2900]  # a repeated point: the row search decides, as before
    picked = np.asarray(open3d.geometry.PointCloud(open3d.utility.Vector3dVector(points))
                        .farthest_point_down_sample(1024, 0).points)
    np.testing.assert_array_equal(_farthest_points(points), _row_positions(points, picked))


if __name__ == "__main__" and sys.argv[1:] == ["--write"]:
    PINS.write_text(json.dumps({"platform": platform_tag(), "cases": observation_hashes()}, indent=1) + "\n")
    print(f"wrote {PINS}")
