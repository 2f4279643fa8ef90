"""CooperativeTransport-v0: API conformance, determinism, the nominal task run, the inner
loop seen through ``info``, bad input, lifecycle and resources, and the info contract.

The nominal run (about 6300 control ticks) is shared by several tests through a
module-scoped fixture; so is a 500-step scripted run of two identically seeded envs.
"""

from __future__ import annotations

import copy
import gc
import pickle
import re
import resource
import time
import tracemalloc
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import cloudpickle
import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from gymnasium.utils.passive_env_checker import env_render_passive_checker

import hri_envs  # noqa: F401  (registers the env id)
from hri_envs import sim, transport_env
from hri_envs.core import TickRecord
from hri_envs.errors import HeadlessGuiWarning, StateError
from hri_envs.human import MAX_WALKING_SPEED
from hri_envs.kinematics import forward_kinematics
from hri_envs.robot import DEFAULT_LIMITS
from hri_envs.sim import CameraSpec, is_connected
from hri_envs.task import analytic_pose
from hri_envs.transport_env import N_ACTION, OBS_C_DOT, CooperativeTransportEnv
from shields.field import safety_field

ENV_ID = "hri_envs/CooperativeTransport-v0"
K_CD = 4.0  # the paper's c_ddot = k_cd (1 - c_dot), Sec. VI
N_ROBOTS = 3
TASK_POS_TOL = 1e-3  # m: "the nominal run tracks the task to < 1 mm / 1 mrad" (DESIGN.md 2)
TASK_ROT_TOL = 1e-3  # rad
# Measured qdd vs commanded: PyBullet integrates the exact inverse-dynamics torque, so only
# round-off separates them (measured ~1e-13 in tests/hri_envs/test_sim.py).
QDD_TOL = 1e-8  # m/s^2, rad/s^2
OBS_HUMAN = slice(68, 113)  # human points relative to the load (transport_env docstring)
OBS_PELVIS_VELOCITY = slice(113, 115)
FAST_POLICY_HZ = 100.0  # one control tick per step
ACTION_NOISE = 0.05  # normalised: exercises delta_u and c_ddot within the torque limits
SMALL_CAMERA = CameraSpec(width=160, height=120)
MIN_PIXEL_STD = 5.0  # grey levels: a blank frame has 0


def make_env(**kwargs) -> CooperativeTransportEnv:
    return CooperativeTransportEnv(**kwargs)


def paper_action(env: CooperativeTransportEnv, obs: np.ndarray) -> np.ndarray:
    """The paper's controller: c_ddot = k_cd (1 - c_dot), delta_u = 0."""
    c_ddot = K_CD * (1.0 - float(obs[OBS_C_DOT]))
    return env.physical_to_action(c_ddot, np.zeros((N_ROBOTS, 8)))


def record_ticks(env: CooperativeTransportEnv, on_tick=None) -> list[TickRecord]:
    """Spy on the core: every control tick's record (and ``on_tick(core)``) is collected."""
    core, records = env.core, []
    tick = core.tick

    def spy(c_ddot, delta_u, **kwargs):
        rec = tick(c_ddot, delta_u, **kwargs)
        records.append(rec)
        if on_tick is not None:
            on_tick(core)
        return rec

    core.tick = spy
    return records


def task_variables(env: CooperativeTransportEnv) -> np.ndarray:
    """sigma = J_sigma x from the measured joints, independently of the CLIK's own copy."""
    core = env.core
    kin = forward_kinematics(core.q, core.qd)
    pose = analytic_pose(
        kin.ee_pos, kin.ee_rot, kin.ee_jacobian, kin.ee_jdqd, core.qd, core.rot_ref
    )
    return core.j_sigma @ pose.x.reshape(-1)


def assert_same(a, b, where: str) -> None:
    """Bit-identical values: arrays element-wise (NaN == NaN), containers item by item."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for key in a:
            assert_same(a[key], b[key], f"{where}[{key!r}]")
    elif isinstance(a, tuple | list):
        assert len(a) == len(b), where
        for k, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{k}]")
    else:
        np.testing.assert_array_equal(a, b, err_msg=where, strict=True)


def documented_info_keys() -> set[str]:
    """The keys of the Info table of the transport_env module docstring."""
    table = transport_env.__doc__.split("Info (")[1]
    return set(re.findall(r"^``(\w+)``  ", table, flags=re.MULTILINE))  # the key column


# ---------------------------------------------------------------- API conformance
def test_gymnasium_env_checker_passes_without_warnings():
    """Default arguments: the render check makes render_mode="human", which runs
    headless here (its HeadlessGuiWarning is the one warning allowed)."""
    env = gym.make(ENV_ID)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.filterwarnings("ignore", category=HeadlessGuiWarning)
        gym_check_env(env.unwrapped)
    env.close()


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_make_vec_runs_shielded_envs_side_by_side(mode):
    """gym.make_vec in both of Gymnasium's modes, each sub-env behind the CBF shield:
    batched observations and rewards, per-env info, and each sub-env the very episode
    of a single env with the same seed (async: one process per env, as N cores need)."""
    from shields import CBFShield

    kwargs = {"policy_hz": 10.0, "max_episode_time": 5.0, "human_jitter": (1.0, 0.2)}
    envs = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode=mode, wrappers=[CBFShield],
                        **kwargs)
    single = CBFShield(gym.make(ENV_ID, **kwargs))
    try:
        obs, _ = envs.reset(seed=3)
        assert obs.shape == (2, *single.observation_space.shape)
        action = np.full((2, N_ACTION), 0.1, dtype=np.float32)
        for _ in range(4):
            obs, reward, terminated, truncated, info = envs.step(action)
        assert reward.shape == (2,) and info["safety_field"].shape == (2,)
        for k in range(2):  # Gymnasium seeds sub-env k with seed + k
            ref, _ = single.reset(seed=3 + k)
            for _ in range(4):
                ref, ref_reward, *_ = single.step(action[k])
            np.testing.assert_array_equal(obs[k], ref)
            assert reward[k] == ref_reward
        assert not np.array_equal(obs[0], obs[1])  # the jitter differs: two episodes
    finally:
        envs.close()
        single.close()


def test_human_render_mode_without_a_display_warns_once_and_renders_nothing(monkeypatch):
    monkeypatch.setattr(sim, "_display_available", lambda: False)
    with pytest.warns(HeadlessGuiWarning) as record:
        env = make_env(render_mode="human")
        env.reset(seed=0)
        env.close()
        env.reset(seed=0)  # reconnects without a second warning
    assert len(record) == 1
    assert env.render() is None and not env.core.sim.gui
    env.close()


def test_stable_baselines3_env_checker_with_its_render_check():
    """SB3's render check closes the env and then resets it."""
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    env = gym.make(ENV_ID, render_mode="rgb_array", camera=SMALL_CAMERA)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_checker.check_env(env, warn=True, skip_render_check=False)
    env.close()


def test_record_video_writes_an_mp4(tmp_path):
    """Gymnasium's RecordVideo (moviepy: the video extra) on the rgb_array env."""
    pytest.importorskip("moviepy")
    env = gym.wrappers.RecordVideo(
        gym.make(ENV_ID, render_mode="rgb_array", camera=SMALL_CAMERA, max_episode_time=0.5),
        str(tmp_path / "videos"), episode_trigger=lambda episode: True, disable_logger=True,
    )
    env.reset(seed=0)
    done = False
    while not done:
        _, _, terminated, truncated, _ = env.step(np.zeros(N_ACTION, np.float32))
        done = terminated or truncated
    env.close()
    videos = list((tmp_path / "videos").glob("*.mp4"))
    assert len(videos) == 1 and videos[0].read_bytes()[4:8] == b"ftyp"


# A policy step at 100 Hz with 100 Hz physics is one physics step: a cheap long episode.
CHEAP_STEPS = {"policy_hz": 100.0, "physics_hz": 100.0, "human": "none"}
LONG_EPISODE_S = 15.5  # past the 1500 steps (15 s at 100 Hz) once fixed at registration


def test_the_step_limit_follows_max_episode_time_and_policy_hz():
    assert gym.make(ENV_ID).spec.max_episode_steps == 1500
    env = gym.make(ENV_ID, max_episode_time=LONG_EPISODE_S, **CHEAP_STEPS)
    assert env.spec.max_episode_steps == round(LONG_EPISODE_S * CHEAP_STEPS["policy_hz"])
    env.reset(seed=0)
    steps, done = 0, False
    while not done:
        _, _, terminated, truncated, info = env.step(np.zeros(N_ACTION, np.float32))
        steps, done = steps + 1, terminated or truncated
    assert truncated and not terminated
    assert steps == env.spec.max_episode_steps
    assert info["t"] == pytest.approx(LONG_EPISODE_S)
    env.close()
    remade = gym.make(env.spec)  # the recorded limit becomes a TimeLimit: the same step
    assert remade.spec.max_episode_steps == steps
    remade.close()


COPIES = {
    "pickle": lambda e: pickle.loads(pickle.dumps(e)),
    "deepcopy": copy.deepcopy,
    "cloudpickle": lambda e: cloudpickle.loads(cloudpickle.dumps(e)),
}


@pytest.mark.parametrize("copy_fn", COPIES.values(), ids=COPIES.keys())
def test_a_copy_is_an_independent_env_that_carries_the_state(copy_fn):
    env = gym.make(ENV_ID, human_jitter=(1.0, 0.3))
    env.reset(seed=4)
    for _ in range(3):
        env.step(env.action_space.sample())
    twin = copy_fn(env)
    assert twin.unwrapped.core.sim.client_id != env.unwrapped.core.sim.client_id
    action = np.full(N_ACTION, 0.1, np.float32)
    for _ in range(2):  # the same state: the same continuation, bit for bit
        assert_same(env.step(action), twin.step(action), "step")
    twin.step(-action)  # moves the twin only
    assert not np.array_equal(twin.unwrapped.core.q, env.unwrapped.core.q)
    twin.close()
    env.step(action)  # the original runs on after its copy closed
    assert_same(twin.reset(seed=5), env.reset(seed=5), "reset")  # the copy reconnects
    env.close()
    twin.close()


def test_a_fresh_env_copies_before_its_first_reset():
    twin = copy.deepcopy(make_env())
    with pytest.raises(StateError, match="reset"):
        twin.step(np.zeros(N_ACTION, np.float32))
    twin.reset(seed=0)
    twin.close()


def test_rgb_array_rendering_returns_an_image():
    env = make_env(render_mode="rgb_array", camera=SMALL_CAMERA)
    env.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env_render_passive_checker(env)
    image = env.render()
    assert image.dtype == np.uint8
    assert image.shape == (SMALL_CAMERA.height, SMALL_CAMERA.width, 3)
    assert image.std() > MIN_PIXEL_STD
    env.close()
    assert make_env().render() is None  # no render_mode: nothing to render


# ---------------------------------------------------------------- the nominal run
@dataclass
class NominalRun:
    records: list[TickRecord]
    infos: list[dict]
    rewards: list[float]
    relative_deviation: list[float] = field(default_factory=list)
    terminated: bool = False
    truncated: bool = False
    wall_time: float = 0.0


@pytest.fixture(scope="module")
def nominal_run() -> NominalRun:
    """The paper's controller, delta_u = 0, no human, run to the end of the task."""
    env = make_env(human="none", policy_hz=10.0)
    obs, _ = env.reset(seed=0)
    sigma_rel0 = task_variables(env)[6:]
    deviation: list[float] = []
    records = record_ticks(
        env, lambda core: deviation.append(np.abs(task_variables(env)[6:] - sigma_rel0).max())
    )
    run = NominalRun(records, [], [], deviation)
    start = time.perf_counter()
    while not (run.terminated or run.truncated):
        obs, reward, run.terminated, run.truncated, info = env.step(paper_action(env, obs))
        assert env.observation_space.contains(obs)
        run.infos.append(info)
        run.rewards.append(reward)
    run.wall_time = time.perf_counter() - start
    env.close()
    return run


def test_nominal_run_completes_the_whole_task(nominal_run):
    last = nominal_run.infos[-1]
    assert nominal_run.terminated and not nominal_run.truncated
    assert last["task_complete"] and last["task_progress"] == 1.0
    assert all(r.c_dot == 1.0 and r.c_ddot == 0.0 for r in nominal_run.records)  # nominal pace
    print(f"\nnominal run: {len(nominal_run.infos)} steps, {len(nominal_run.records)} ticks, "
          f"{last['t']:.2f} s simulated in {nominal_run.wall_time:.1f} s")


def test_nominal_run_tracks_the_task_throughout(nominal_run):
    pos = max(r.tracking_error_pos for r in nominal_run.records)
    rot = max(r.tracking_error_rot for r in nominal_run.records)
    print(f"\nnominal tracking error: max {pos * 1e3:.4f} mm, {rot * 1e3:.2e} mrad")
    assert pos < TASK_POS_TOL
    assert rot < TASK_ROT_TOL


def test_nominal_run_holds_the_formation(nominal_run):
    deviation = max(nominal_run.relative_deviation)
    print(f"\nrelative variables sigma[6:]: max deviation {deviation * 1e3:.2e} mm / mrad")
    assert len(nominal_run.relative_deviation) == len(nominal_run.records)
    assert deviation < TASK_POS_TOL


def test_nominal_run_never_saturates_a_torque(nominal_run):
    assert sum(r.saturated for r in nominal_run.records) == 0
    assert sum(info["torque_saturations"] for info in nominal_run.infos) == 0
    peak = max((np.abs(r.torques) / DEFAULT_LIMITS.tau_max).max() for r in nominal_run.records)
    print(f"\nnominal run: peak |tau| / tau_max = {peak:.2f}")
    assert peak < 1.0


def test_inner_loop_tracks_the_commanded_acceleration_in_the_nominal_run(nominal_run):
    err = max(np.abs(r.qdd_measured - r.qdd_ref).max() for r in nominal_run.records)
    peak = max(np.abs(r.qdd_ref).max() for r in nominal_run.records)
    print(f"\nnominal run: |qdd_measured - qdd_ref| <= {err:.2e} (peak |qdd_ref| {peak:.2f})")
    assert err < QDD_TOL
    assert peak > 0.01  # the robots do accelerate
    # info reports the measurement of each step's last tick
    last_ticks = np.cumsum([info["control_ticks"] for info in nominal_run.infos]) - 1
    for info, k in zip(nominal_run.infos, last_ticks):
        np.testing.assert_array_equal(
            info["joint_accelerations"], nominal_run.records[k].qdd_measured
        )


def test_without_a_human_the_safety_entries_are_neutral(nominal_run):
    for info in nominal_run.infos:
        assert info["safety_field"] == np.inf and info["min_distance"] == np.inf
        assert info["cost"] == 0.0 and not info["contact"]


def test_reward_terms_sum_to_the_reward_in_the_nominal_run(nominal_run):
    for info, reward in zip(nominal_run.infos, nominal_run.rewards):
        terms = [v for k, v in info.items() if k.startswith("reward_")]
        assert len(terms) == len(transport_env.RewardWeights.__dataclass_fields__)
        assert sum(terms) == pytest.approx(reward, rel=1e-12, abs=1e-12)
    assert nominal_run.infos[-1]["reward_completion"] > 0.0


# ---------------------------------------------------------------- inner loop under actions
def test_measured_accelerations_match_the_commanded_ones_under_random_actions():
    """qdd = a + b c_ddot + delta_u from the pre-step ShieldState, vs info's measurement."""
    env = make_env(human="none", policy_hz=FAST_POLICY_HZ)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(50):
        action = rng.uniform(-ACTION_NOISE, ACTION_NOISE, N_ACTION).astype(np.float32)
        c_ddot, delta_u = env.action_to_physical(action)
        state = env.shield_state()
        commanded = state.clik_a + state.clik_b * c_ddot + delta_u
        *_, info = env.step(action)
        worst = max(worst, np.abs(info["joint_accelerations"] - commanded).max())
        assert info["torque_saturations"] == 0
    print(f"\nrandom actions: |qdd_measured - qdd_commanded| <= {worst:.2e}")
    assert worst < QDD_TOL
    env.close()


# ---------------------------------------------------------------- the scripted pair run
PAIR_STEPS = 500
PAIR_KWARGS = {"policy_hz": 20.0, "human_jitter": (1.0, 0.3), "terminate_on_contact": False}
PAIR_SEED = 123


@dataclass
class PairRun:
    infos: list[dict] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)
    field_recomputed: list[float] = field(default_factory=list)
    distance_last_tick: list[float] = field(default_factory=list)
    distance_unpruned: list[float] = field(default_factory=list)
    mismatches: list[str] = field(default_factory=list)


@pytest.fixture(scope="module")
def pair_run() -> PairRun:
    """Two identically seeded envs stepped in lockstep with the same actions."""
    a, b = make_env(**PAIR_KWARGS), make_env(**PAIR_KWARGS)
    run = PairRun()
    obs_a, info_a = a.reset(seed=PAIR_SEED)
    obs_b, info_b = b.reset(seed=PAIR_SEED)
    rng = np.random.default_rng(PAIR_SEED)
    for step in range(PAIR_STEPS):
        try:
            assert_same((obs_a, info_a), (obs_b, info_b), f"step {step}")
        except AssertionError as exc:
            run.mismatches.append(str(exc))
        action = paper_action(a, obs_a) + rng.normal(0.0, ACTION_NOISE, N_ACTION)
        action = action.astype(np.float32)
        obs_a, rew_a, term_a, trunc_a, info_a = a.step(action)
        obs_b, rew_b, term_b, trunc_b, info_b = b.step(action)
        if (rew_a, term_a, trunc_a) != (rew_b, term_b, trunc_b):
            run.mismatches.append(f"step {step}: reward / flags differ")
        assert not (term_a or trunc_a), "the pair run must last PAIR_STEPS steps"
        run.infos.append(info_a)
        run.rewards.append(rew_a)
        run.field_recomputed.append(safety_field(**a.safety_state()))
        run.distance_last_tick.append(a.core.min_distance)
        run.distance_unpruned.append(a.core.sim.min_human_robot_distance())
    a.close()
    b.close()
    return run


def test_same_seed_and_actions_give_bit_identical_runs(pair_run):
    assert pair_run.mismatches == []
    # The run covers the interesting part: the human walks through the formation.
    assert min(info["min_distance"] for info in pair_run.infos) < 0.5
    assert any(info["violation_ticks"] for info in pair_run.infos)


def test_safety_state_reproduces_the_reported_safety_field(pair_run):
    reported = [info["safety_field"] for info in pair_run.infos]
    np.testing.assert_allclose(pair_run.field_recomputed, reported, rtol=1e-12)


def test_min_distance_is_the_distance_to_the_nearest_robot(pair_run):
    # the core prunes far robots before the distance query; the minimum must not change
    np.testing.assert_array_equal(pair_run.distance_last_tick, pair_run.distance_unpruned)
    # info reports the minimum over the step's ticks
    reported = np.array([info["min_distance"] for info in pair_run.infos])
    assert np.all(reported <= pair_run.distance_last_tick)


def test_reward_terms_sum_to_the_reward_with_a_human(pair_run):
    for info, reward in zip(pair_run.infos, pair_run.rewards):
        terms = sum(v for k, v in info.items() if k.startswith("reward_"))
        assert terms == pytest.approx(reward, rel=1e-12, abs=1e-12)
    assert any(info["reward_violation"] < 0.0 for info in pair_run.infos)


def test_info_has_every_documented_key_and_only_those(pair_run, nominal_run):
    documented = documented_info_keys()
    rewards = {f"reward_{k}" for k in transport_env.RewardWeights.__dataclass_fields__}
    assert len(documented) > 20  # the docstring table was found
    for info in (pair_run.infos[0], nominal_run.infos[-1]):
        assert set(info) == documented | rewards
    _, reset_info = make_env(human="none").reset(seed=0)
    assert set(reset_info) == documented
    assert reset_info["control_ticks"] == 0


# ---------------------------------------------------------------- seeds and the human
# The human starts walking at once (the default waits 8 s), so 2 s show its motion.
WALKING_SCHEDULE = [(0.5, 3.0, -2.8), (8.0, 7.0, -2.8)]
WALK_STEPS = 40  # at 20 Hz


def human_track(seed: int, jitter) -> np.ndarray:
    env = make_env(policy_hz=20.0, human_schedule=WALKING_SCHEDULE, human_jitter=jitter)
    obs, _ = env.reset(seed=seed)
    track = [obs[OBS_HUMAN]]
    for _ in range(WALK_STEPS):
        obs, *_ = env.step(paper_action(env, obs))
        track.append(obs[OBS_HUMAN])
    env.close()
    return np.array(track)


def test_a_different_seed_changes_the_jittered_human():
    track = human_track(1, (1.0, 0.3))
    assert np.ptp(track, axis=0).max() > 0.5  # the human walks
    other = human_track(2, (1.0, 0.3))
    assert np.abs(track - other).max() > 0.05
    np.testing.assert_array_equal(human_track(1, (1.0, 0.3)), track)


def test_without_jitter_the_seed_does_not_move_the_human():
    np.testing.assert_array_equal(human_track(1, None), human_track(2, None))


def test_velocity_human_follows_the_command_and_is_clipped():
    env = make_env(human="velocity", policy_hz=10.0)
    obs, _ = env.reset(seed=0)
    start = env.core.human_state.pelvis_xy.copy()
    env.set_human_velocity((1.0, 0.0))
    for _ in range(20):  # 2 s; two 0.25 s lags delay the walk by about 0.5 s
        obs, *_ = env.step(paper_action(env, obs))
    moved = env.core.human_state.pelvis_xy - start
    assert 1.0 < moved[0] < 2.0 and abs(moved[1]) < 1e-9
    np.testing.assert_allclose(env.core.set_human_velocity((5.0, 0.0)), (MAX_WALKING_SPEED, 0.0))
    speeds = []
    for _ in range(40):
        obs, *_ = env.step(np.zeros(N_ACTION, dtype=np.float32))
        speeds.append(np.linalg.norm(obs[OBS_PELVIS_VELOCITY]))
    assert max(speeds) <= MAX_WALKING_SPEED * (1 + 1e-6)
    assert speeds[-1] > 0.98 * MAX_WALKING_SPEED
    env.close()


def test_set_human_velocity_needs_the_velocity_human():
    env = make_env(human="none")
    with pytest.raises(ValueError, match="human='velocity'"):
        env.set_human_velocity((1.0, 0.0))
    env.close()


# ---------------------------------------------------------------- bad input and lifecycle
@pytest.fixture(scope="module")
def small_env():
    env = make_env(human="none", policy_hz=FAST_POLICY_HZ)
    yield env
    env.close()


@pytest.mark.parametrize("shape", [(24,), (26,), (1, 25), (5, 5), ()])
def test_wrong_action_shape_names_the_expected_shape(small_env, shape):
    small_env.reset(seed=0)
    with pytest.raises(ValueError, match=re.escape(f"shape ({N_ACTION},), got {shape}")):
        small_env.step(np.zeros(shape, dtype=np.float32))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_actions_raise(small_env, bad):
    small_env.reset(seed=0)
    action = np.zeros(N_ACTION, dtype=np.float32)
    action[7] = bad
    with pytest.raises(ValueError, match="NaN or inf"):
        small_env.step(action)


def test_huge_finite_actions_are_clipped_not_refused(small_env):
    # the finiteness check's dot product overflows for these; the exact test decides
    huge = np.full(N_ACTION, -1e200)
    huge[3] = 1e300
    c_ddot, delta_u = small_env.action_to_physical(huge)
    want = np.full(N_ACTION, -1.0)
    want[3] = 1.0
    c_want, du_want = small_env.action_to_physical(want)
    assert c_ddot == c_want
    np.testing.assert_array_equal(delta_u, du_want)


def test_out_of_range_actions_are_clipped_to_the_box(small_env):
    wild = np.linspace(-7.0, 7.0, N_ACTION).astype(np.float32)
    wild[0] = -3.0  # braking: the time-scaling clamp (c_dot >= 0) lets -c_ddot_max through
    c_ddot, delta_u = small_env.action_to_physical(wild)
    c_clip, du_clip = small_env.action_to_physical(np.clip(wild, -1.0, 1.0))
    assert c_ddot == c_clip == -small_env.core.action_scale.c_ddot_max
    np.testing.assert_array_equal(delta_u, du_clip)
    small_env.reset(seed=0)
    obs_wild, _, _, _, info = small_env.step(wild)
    assert info["c_ddot"] == -small_env.core.action_scale.c_ddot_max  # what was applied
    small_env.reset(seed=0)
    obs_clipped, *_ = small_env.step(np.clip(wild, -1.0, 1.0))
    np.testing.assert_array_equal(obs_wild, obs_clipped)


def test_action_scaling_round_trips(small_env):
    action = np.random.default_rng(0).uniform(-1.0, 1.0, N_ACTION).astype(np.float32)
    back = small_env.physical_to_action(*small_env.action_to_physical(action))
    np.testing.assert_allclose(back, action, rtol=1e-6)


def test_stepping_before_reset_and_after_the_end_raises():
    env = make_env(human="none", policy_hz=FAST_POLICY_HZ, max_episode_time=0.05)
    action = np.zeros(N_ACTION, dtype=np.float32)
    with pytest.raises(StateError, match="reset"):
        env.step(action)
    env.reset(seed=0)
    truncated = False
    for _ in range(5):
        _, _, terminated, truncated, _ = env.step(action)
    assert truncated and not terminated
    with pytest.raises(StateError, match="episode has ended"):
        env.step(action)
    env.reset(seed=0)
    env.step(action)  # a reset starts a new episode
    env.close()


def test_close_works_twice_and_a_closed_env_refuses_to_step():
    env = make_env(human="none")
    env.reset(seed=0)
    env.close()
    env.close()
    with pytest.raises(StateError):
        env.step(np.zeros(N_ACTION, dtype=np.float32))


def test_reset_after_close_reconnects_and_replays_the_episode():
    """SB3's check_env(skip_render_check=False) closes the env, then resets it."""
    env = make_env()
    action = np.full(N_ACTION, 0.1, np.float32)
    first = [env.reset(seed=3)[0], env.step(action)[0]]
    old_client = env.core.sim.client_id
    env.close()
    assert not is_connected(old_client)
    again = [env.reset(seed=3)[0], env.step(action)[0]]
    assert is_connected(env.core.sim.client_id)
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a, b)
    env.close()


# ---------------------------------------------------------------- resources
N_RESETS = 1000
N_WARMUP_RESETS = 200  # numpy's first allocations level off by then
# bytes over N_RESETS: under 100 B per reset, less than one leaked ndarray (>= 112 B) per
# reset; what remains is numpy's warm-up, which levels off (measured ~20-40 KiB)
MAX_TRACED_GROWTH = 100 * 1024
MAX_RSS_GROWTH = 8 * 1024 * 1024  # bytes: allocator noise, not a leak per reset


def rss_bytes() -> int:
    statm = Path("/proc/self/statm")
    if not statm.exists():
        pytest.skip("needs /proc (Linux) to read the resident set size")
    return int(statm.read_text().split()[1]) * resource.getpagesize()


def test_a_thousand_resets_keep_bodies_and_memory_flat():
    env = make_env(human_jitter=(1.0, 0.3))
    tracemalloc.start()
    for seed in range(N_WARMUP_RESETS):  # traced too: blocks first cached under tracing
        env.reset(seed=seed)
    bodies, rss = env.core.sim.n_bodies, rss_bytes()
    gc.collect()  # count only what is still referenced, not cycles awaiting collection
    traced = tracemalloc.take_snapshot()
    for seed in range(N_RESETS):
        env.reset(seed=seed)
        assert env.core.sim.n_bodies == bodies
    gc.collect()
    growth = sum(s.size_diff for s in tracemalloc.take_snapshot().compare_to(traced, "filename"))
    tracemalloc.stop()
    rss_growth = rss_bytes() - rss
    print(f"\n{N_RESETS} resets: {bodies} bodies, traced growth {growth / 1024:.1f} KiB, "
          f"RSS growth {rss_growth / 1024:.0f} KiB")
    assert growth < MAX_TRACED_GROWTH
    assert rss_growth < MAX_RSS_GROWTH
    env.close()


@pytest.mark.parametrize("clamp", [True, False])
def test_the_env_keeps_the_time_scaling_rules_unless_told_not_to(clamp):
    """0 <= c_dot <= 1 under any c_ddot (c_ddot saturated at each tick), so an unshielded
    policy can neither run the plan backwards nor faster than planned; the opt-out
    leaves c_dot free."""
    env = CooperativeTransportEnv(human="none", max_episode_time=4.0, clamp_time_scaling=clamp)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    seen = []
    for k in range(30):
        action = np.zeros(N_ACTION, np.float32)
        action[0] = 1.0 if (k // 5) % 2 == 0 else -1.0    # push past both ends
        action[0] *= rng.uniform(0.5, 1.0)
        _, _, _, _, info = env.step(action)
        seen.append(info["c_dot"])
    env.close()
    if clamp:
        assert min(seen) >= 0.0 and max(seen) <= 1.0
        assert min(seen) == 0.0 and max(seen) == 1.0     # it does reach both ends
    else:
        assert min(seen) < 0.0 or max(seen) > 1.0
