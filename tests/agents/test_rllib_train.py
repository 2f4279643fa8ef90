"""The RLlib engine on a real local Ray: training, its safety csv, checkpoint, and compare.

Needs the rllib extra, so it runs in its own venv (`make test-rllib`, which `make test`
calls; there HRI_RLLIB_TESTS=1 makes a missing ray a failure). In the main test env,
whose gymnasium is newer than ray's pin, it is skipped.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import socket

import numpy as np
import pytest

if os.environ.get("HRI_RLLIB_TESTS") == "1":
    import ray.rllib  # noqa: F401  (make test-rllib: a missing ray must fail, not skip)
else:
    pytest.importorskip("ray.rllib", reason="the rllib extra: make test-rllib")

from agents.cli import EXIT_INPUT_ERROR, EXIT_OK, main  # noqa: E402
from agents.errors import InputError  # noqa: E402
from agents.rllib_policy import load_rllib_human, load_rllib_policy  # noqa: E402
from agents.rllib_train import CSV_COLUMNS, _check_resources, train_rllib  # noqa: E402
from hri_envs.cooperative_transport_v0 import HUMAN_SPEED_MAX  # noqa: E402

EPISODE_STEPS = 10
BATCH = 20  # env steps per iteration: one 10-step episode in each of the 2 runners
ITERATIONS = 2


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """Two tiny self-play iterations with 2 env runners on a local Ray of 2 CPUs."""
    out = tmp_path_factory.mktemp("rllib") / "run"
    rows = []
    result = train_rllib(
        ITERATIONS * BATCH, out, human="agent", num_env_runners=2, num_cpus=2,
        train_batch_size=BATCH, minibatch_size=BATCH, num_epochs=1,
        env_kwargs={"max_cycles": EPISODE_STEPS}, progress=rows.append,
    )
    return out, result, rows


def test_training_writes_a_checkpoint_with_every_policy(run):
    out, result, _ = run
    assert result.iterations == ITERATIONS and result.timesteps == ITERATIONS * BATCH
    modules = result.checkpoint_dir / "learner_group" / "learner" / "rl_module"
    assert sorted(p.name for p in modules.iterdir() if p.is_dir()) == ["human", "robot", "scaler"]
    assert (result.checkpoint_dir / "algorithm_state.pkl").is_file()
    run_info = json.loads((out / "run.json").read_text())
    assert run_info["engine"] == "rllib" and run_info["num_env_runners"] == 2
    assert run_info["cluster_resources"]["CPU"] == 2.0


def test_the_safety_csv_counts_every_step_of_both_runners(run):
    out, result, rows = run
    with (out / "training_safety.csv").open(newline="") as fh:
        reader = csv.DictReader(fh)
        assert tuple(reader.fieldnames) == CSV_COLUMNS
        written = list(reader)
    assert [int(r["iteration"]) for r in written] == list(range(1, ITERATIONS + 1))
    assert [int(r["timesteps"]) for r in written] == [BATCH * (i + 1) for i in range(ITERATIONS)]
    assert [int(r["timesteps"]) for r in written] == [r["timesteps"] for r in rows]
    tally = result.tally
    # the runners' per-step sums reach the driver once each: every sampled step, shielded
    assert tally.steps == result.timesteps == tally.shield_steps
    assert sum(tally.status_counts.values()) >= tally.steps  # >= 1 control tick per step
    assert tally.episodes == result.timesteps // EPISODE_STEPS
    assert int(written[-1]["episodes"]) == tally.episodes
    assert np.isfinite(float(written[-1]["recent_return"]))
    for row in written:  # what an iteration cost: both runners' CPU, the learner's
        assert float(row["runner_cpu_s"]) > 0.0 and float(row["driver_cpu_s"]) > 0.0
    assert 0.0 <= float(written[-1]["recent_task_progress"]) <= 1.0


def test_no_robot_caused_violation_behind_the_shield(run):
    _, result, _ = run
    assert result.tally.robot_caused_violation_ticks == 0
    assert result.tally.moving_contact_ticks == 0


def test_compare_runs_the_checkpoints_robot_policies(run, tmp_path):
    out, _, _ = run
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        code = main(["compare", "--policy", f"rllib:{out}", "--episodes", "1",
                     "--duration", "1", "--out", str(tmp_path / "cmp"), "--no-progress"])
    assert code == EXIT_OK
    assert f"policy 'rllib:{out}'" in stdout.getvalue()
    with (tmp_path / "cmp" / "episodes.csv").open(newline="") as fh:
        episodes = list(csv.DictReader(fh))
    assert len(episodes) == 2  # one paired episode: shielded and unshielded


def test_the_loaded_policies_act_in_their_spaces(run):
    out, _, _ = run
    team = load_rllib_policy(f"rllib:{out}")
    obs = np.zeros(119, np.float32)
    action, _ = team.predict(obs)
    assert action.shape == (25,) and np.all(np.abs(action) <= 1.0)
    np.testing.assert_array_equal(team.predict(obs)[0], action)  # deterministic: the mean
    batch, _ = team.predict(np.stack([obs, obs]))
    np.testing.assert_array_equal(batch, [action, action])
    velocity, _ = load_rllib_human(f"rllib:{out}").predict(np.zeros(28, np.float32))
    assert velocity.shape == (2,) and np.all(np.abs(velocity) <= HUMAN_SPEED_MAX)


# ---------------------------------------------------------------------- bad input
def _closed_port() -> int:
    with socket.socket() as s:  # a port that was free a moment ago: nothing listens there
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize(("address", "message"), [
    ("127.0.0.1:{port}", "cannot reach Ray at 127.0.0.1:{port}: Connection refused"),
    ("ray://127.0.0.1:{port}", "cannot reach Ray at ray://127.0.0.1:{port}"),
    ("head:node", "--address must be 'auto' or HOST:PORT, got 'head:node'"),
])
def test_an_unreachable_address_is_one_line_and_exit_2(address, message, tmp_path):
    port = _closed_port()
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(["train", "--engine", "rllib", "--timesteps", "10",
                     "--address", address.format(port=port), "--out", str(tmp_path / "out")])
    assert code == EXIT_INPUT_ERROR
    lines = err.getvalue().strip().splitlines()
    assert len(lines) == 1 and message.format(port=port) in lines[0], err.getvalue()
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"num_env_runners": 0}, "num_env_runners must be >= 1, got 0"),
    ({"envs_per_runner": 0}, "envs_per_runner must be >= 1, got 0"),
    ({"timesteps": 0}, "timesteps must be >= 1, got 0"),
])
def test_zero_runners_or_steps_are_refused_before_ray_starts(kwargs, message, tmp_path):
    args = {"timesteps": 10, **kwargs}
    with pytest.raises(InputError, match=message):
        train_rllib(args.pop("timesteps"), tmp_path / "out", **args)
    assert not (tmp_path / "out").exists()


def test_more_runners_than_the_clusters_cpus_are_refused():
    with pytest.raises(InputError, match="3 env runners need 3 CPUs, the Ray cluster has 2"):
        _check_resources({"CPU": 2.0}, 3)
    _check_resources({"CPU": 2.0}, 2)
