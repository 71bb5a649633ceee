"""Training loop on the toy env: seeding, resume (also after a SIGKILL), checkpoints and load_policy,
learning progress, the `v2g train --resume` errors."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
import torch
from rl_toy_env import ToyVecEnv

from v2g_ros.rl.checkpoint import load_policy, load_policy_checkpoint, load_training_state
from v2g_ros.rl.config import TrainConfig, TrainConfigError, load_train_config, train_config_from_dict
from v2g_ros.rl.cpo import CPOCase
from v2g_ros.rl.macpo import MACPO
from v2g_ros.rl.fleet import fleet_observation
from v2g_ros.rl.train import train


def toy_factory(cfg: TrainConfig) -> ToyVecEnv:
    return ToyVecEnv(n_days=cfg.n_parallel_days, n_agents=2, n_steps=5)


def small_config(**overrides) -> TrainConfig:
    base = dict(episodes=6, n_parallel_days=2, hidden_sizes=(8,), critic_epochs=2,
                ppo_epochs=2, ppo_minibatches=2)
    base.update(overrides)
    return TrainConfig(**base)


def run(tmp_path, name, **overrides):
    return train(small_config(**overrides), tmp_path / name, env_factory=toy_factory, progress=False,
                 make_figures=False)


def policy_tensors(path):
    return [t for state in load_policy_checkpoint(path)["policies"] for t in state.values()]


@pytest.mark.parametrize("algo", ["macpo", "ppo"])
def test_same_seed_same_weights_other_seed_other_weights(tmp_path, algo):
    first = policy_tensors(run(tmp_path, "a", algo=algo).policy_path)
    second = policy_tensors(run(tmp_path, "b", algo=algo).policy_path)
    other = policy_tensors(run(tmp_path, "c", algo=algo, seed=1).policy_path)
    assert all(torch.equal(x, y) for x, y in zip(first, second))
    assert not all(torch.equal(x, y) for x, y in zip(first, other))


@pytest.mark.parametrize("algo, extra", [("macpo", {}), ("ppo", {}), ("macpo", {"value_normalization": True})])
def test_resume_continues_exactly(tmp_path, algo, extra):
    straight = run(tmp_path, "straight", algo=algo, **extra)
    half = run(tmp_path, "half", algo=algo, episodes=3, **extra)
    resumed = train(small_config(algo=algo, **extra), half.out_dir, env_factory=toy_factory, progress=False,
                    make_figures=False, resume=half.out_dir / "training_state.pt")
    assert resumed.episodes == 6
    assert all(torch.equal(x, y) for x, y in zip(policy_tensors(straight.policy_path),
                                                 policy_tensors(resumed.policy_path)))
    straight_log = (straight.out_dir / "train_log.csv").read_text().splitlines()
    resumed_log = (resumed.out_dir / "train_log.csv").read_text().splitlines()
    assert len(resumed_log) == len(straight_log) == 7

    def strip(line):  # drop the timing columns (rollout_s, update_s)
        return line.rsplit(",", 2)[0]

    assert [strip(x) for x in resumed_log] == [strip(x) for x in straight_log]


def test_resume_keeps_an_older_log_without_the_newer_columns(tmp_path):
    half = run(tmp_path, "half", algo="ppo", episodes=3)
    log_path = half.out_dir / "train_log.csv"
    old = pd.read_csv(log_path).drop(columns=["std_agent0"])  # a log written before std was logged
    old.to_csv(log_path, index=False)
    train(small_config(algo="ppo"), half.out_dir, env_factory=toy_factory, progress=False, make_figures=False,
          resume=half.out_dir / "training_state.pt")
    log = pd.read_csv(log_path)
    assert list(log["episode"]) == list(range(6))
    assert log["std_agent0"].iloc[:3].isna().all() and log["std_agent0"].iloc[3:].notna().all()
    pd.testing.assert_frame_equal(log.iloc[:3][old.columns], old)


def test_resume_refuses_a_changed_config(tmp_path):
    half = run(tmp_path, "half", episodes=3)
    with pytest.raises(ValueError, match="max_kl"):
        train(small_config(max_kl=0.5), tmp_path / "other", env_factory=toy_factory, progress=False,
              make_figures=False, resume=half.out_dir / "training_state.pt")


def test_load_policy_is_the_deterministic_torch_mean_action(tmp_path):
    result = run(tmp_path, "m")
    policy = load_policy(result.policy_path)
    data = load_policy_checkpoint(result.policy_path)
    model = MACPO(2, 28, 4, TrainConfig(**{**data["config"], "hidden_sizes": tuple(data["config"]["hidden_sizes"])}))
    for torch_policy, state in zip(model.policies, data["policies"]):
        torch_policy.load_state_dict(state)
    obs = ToyVecEnv(n_agents=2).reset(seed=5)[0]
    normalized = torch.as_tensor(policy.normalizer.normalize(obs))
    with torch.no_grad():
        expected = np.array([float(p.mean_action(normalized[i : i + 1])) for i, p in enumerate(model.policies)])
    actions = policy(obs)
    assert actions.shape == (2,)
    np.testing.assert_allclose(actions, expected, rtol=1e-5, atol=1e-6)
    assert np.array_equal(policy(obs), actions)  # deterministic
    summary = json.loads((result.out_dir / "policy.json").read_text())
    assert summary["seed"] == 0 and summary["episodes"] == 6


def test_ppo_policy_broadcasts_one_fleet_action(tmp_path):
    policy = load_policy(run(tmp_path, "p", algo="ppo").policy_path)
    actions = policy(ToyVecEnv(n_agents=2).reset(seed=5)[0])
    assert actions.shape == (2,) and actions[0] == actions[1]


def test_fleet_observation_sums_energy_features_only():
    obs = np.arange(2 * 3 * 28, dtype=float).reshape(2, 3, 28)
    fleet = fleet_observation(obs)
    assert fleet.shape == (2, 1, 28)
    np.testing.assert_array_equal(fleet[:, 0, :24], obs[:, 0, :24])
    np.testing.assert_array_equal(fleet[:, 0, 24], obs[:, :, 24].sum(axis=1))
    np.testing.assert_array_equal(fleet[:, 0, 27], obs[:, :, 27].sum(axis=1))
    np.testing.assert_array_equal(fleet[:, 0, 25:27], obs[:, 0, 25:27])


def test_load_policy_rejects_wrong_shapes_and_files(tmp_path):
    policy = load_policy(run(tmp_path, "m").policy_path)
    with pytest.raises(ValueError, match="expected"):
        policy(np.zeros((3, 28)))
    with pytest.raises(FileNotFoundError, match="v2g train"):
        load_policy(tmp_path / "missing.pt")


def test_macpo_improves_the_toy_reward_and_logs_cases(tmp_path):
    result = train(TrainConfig(episodes=60, n_parallel_days=8, hidden_sizes=(16,), max_kl=0.05), tmp_path / "learn",
                   env_factory=toy_factory, progress=False, make_figures=True)
    means = result.summary["window_means"]["reward"]
    assert means["last"] > 0.6 * means["first"]  # tracking error at least 40 % smaller (rewards < 0)
    import pandas as pd

    log = pd.read_csv(result.log_path)
    case_columns = [f"n_case_{case.name.lower()}" for case in CPOCase]
    assert (log[case_columns].sum(axis=1) == 2).all()  # one CPO case per agent per iteration
    assert (log[["kl_agent0", "kl_agent1"]] <= 0.05 + 1e-9).all().all()
    assert (result.out_dir / "training_curve.png").stat().st_size > 10_000
    assert (result.out_dir / "learning_diagnostics.png").stat().st_size > 10_000


def test_resume_at_the_saved_episode_only_exports(tmp_path):
    half = run(tmp_path, "half", episodes=3)
    exported = train(small_config(episodes=3), tmp_path / "export", env_factory=toy_factory, progress=False,
                     make_figures=False, resume=half.out_dir / "training_state.pt")
    assert exported.episodes == 3
    assert all(torch.equal(x, y) for x, y in zip(policy_tensors(half.policy_path),
                                                 policy_tensors(exported.policy_path)))
    assert len((exported.out_dir / "train_log.csv").read_text().splitlines()) == 4  # header + 3 episodes


KILLED_RUN = """
import json, sys, threading
sys.path.insert(0, {test_dir!r})
from rl_toy_env import ToyVecEnv
from v2g_ros.rl.config import train_config_from_dict
from v2g_ros.rl.train import train


class BlocksAtSeed(ToyVecEnv):
    \"\"\"The toy env; its reset for day seed {block_seed} says so in a file, then waits to be killed.\"\"\"

    def reset(self, seed=None):
        if seed == {block_seed}:
            open({marker!r}, "w").close()
            threading.Event().wait()
        return super().reset(seed=seed)


train(train_config_from_dict(json.loads({config!r})), {out!r}, progress=False, make_figures=False,
      env_factory=lambda cfg: BlocksAtSeed(n_days=cfg.n_parallel_days, n_agents=2, n_steps=5))
"""


def wait_for(path: Path, process: subprocess.Popen) -> None:
    deadline = time.monotonic() + 600  # a guard against a hung test, not a speed requirement
    while not path.exists():
        assert process.poll() is None, f"the training process ended early ({process.returncode})"
        assert time.monotonic() < deadline, f"{path} never appeared"
        time.sleep(0.05)


@pytest.mark.parametrize("algo", ["macpo", "ppo"])
def test_a_run_killed_after_a_save_resumes_bit_identical(tmp_path, algo):
    cfg = small_config(algo=algo, checkpoint_every_s=1e-9)  # a state after every episode
    killed_at = 4  # the process blocks in the rollout of episode 4 and is SIGKILLed there
    marker, out = tmp_path / "blocked", tmp_path / "killed"
    script = KILLED_RUN.format(test_dir=str(Path(__file__).parent), block_seed=cfg.day_seed(killed_at),
                               marker=str(marker), config=json.dumps(cfg.to_dict()), out=str(out))
    process = subprocess.Popen([sys.executable, "-c", script])
    try:
        wait_for(marker, process)
    finally:
        process.send_signal(signal.SIGKILL)
        process.wait()
    assert process.returncode == -signal.SIGKILL
    assert load_training_state(out / "training_state.pt")["episode"] == killed_at
    resumed = train(cfg, out, env_factory=toy_factory, progress=False, make_figures=False,
                    resume=out / "training_state.pt")
    straight = train(cfg, tmp_path / "straight", env_factory=toy_factory, progress=False, make_figures=False)
    assert resumed.episodes == straight.episodes == 6
    assert all(torch.equal(x, y) for x, y in zip(policy_tensors(straight.policy_path),
                                                 policy_tensors(resumed.policy_path)))
    end_resumed = load_training_state(out / "training_state.pt")
    end_straight = load_training_state(tmp_path / "straight" / "training_state.pt")
    assert end_resumed["algorithm"].keys() == end_straight["algorithm"].keys()
    assert all(torch.equal(end_resumed["algorithm"][k], end_straight["algorithm"][k]) for k in end_straight["algorithm"])
    assert torch.equal(end_resumed["torch_generator"], end_straight["torch_generator"])
    assert end_resumed["numpy_rng"] == end_straight["numpy_rng"]
    def strip(line):
        return line.rsplit(",", 2)[0]  # drop the timing columns (rollout_s, update_s)

    assert ([strip(x) for x in (out / "train_log.csv").read_text().splitlines()]
            == [strip(x) for x in (tmp_path / "straight" / "train_log.csv").read_text().splitlines()])


KILLED_SAVE = """
import os, signal, sys
import torch
from v2g_ros.rl.checkpoint import save_atomically

real_save = torch.save


def save_then_die(obj, handle, *args, **kwargs):
    handle.write(b"PK half a file")
    handle.flush()
    os.kill(os.getpid(), signal.SIGKILL)


torch.save = save_then_die
save_atomically({{"episode": 7}}, __import__("pathlib").Path({path!r}))
"""


def test_a_process_killed_while_saving_leaves_the_previous_state(tmp_path):
    half = run(tmp_path, "half", episodes=3)
    path = half.out_dir / "training_state.pt"
    before = path.read_bytes()
    process = subprocess.run([sys.executable, "-c", KILLED_SAVE.format(path=str(path))])
    assert process.returncode == -signal.SIGKILL
    assert path.read_bytes() == before and load_training_state(path)["episode"] == 3
    resumed = train(small_config(), half.out_dir, env_factory=toy_factory, progress=False, make_figures=False,
                    resume=path)  # the temporary file the killed save left beside it does not matter
    assert resumed.episodes == 6


def test_training_state_is_saved_by_wall_time_and_at_the_end(tmp_path, monkeypatch):
    import v2g_ros.rl.train as train_module

    saved = []
    real = train_module.save_training_state
    monkeypatch.setattr(train_module, "save_training_state",
                        lambda path, *args: saved.append(args[-2]) or real(path, *args))
    clock = iter(np.arange(0.0, 1000.0, 50.0))  # each reading of train's clock 50 s after the previous one
    monkeypatch.setattr(train_module, "time", SimpleNamespace(perf_counter=time.perf_counter,
                                                              monotonic=lambda: float(next(clock))))
    run(tmp_path, "timed", checkpoint_every_s=120.0)
    # start 0; episode 1 ends at 50 s, 2 at 100 s, 3 at 150 s -> saved (clock 200); 4: 250, 5: 300,
    # 6: 350 s -> 150 s after the save, but the end saves anyway
    assert saved == [3, 6]


def test_v2g_train_resume_without_a_state_says_so_in_one_line(tmp_path, capsys):
    import argparse

    from v2g_ros.commands import train as command

    parser = argparse.ArgumentParser()
    command.add_arguments(parser)
    missing = tmp_path / "runs" / "training_state.pt"
    assert command.run(parser.parse_args(["--resume", str(missing), "--out", str(tmp_path / "out")])) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and f"--resume {missing}: no training state there" in error
    assert "leave --resume out to start from episode 0" in error and not (tmp_path / "out").exists()


def test_v2g_train_refuses_a_foreign_resume_file_in_one_line(tmp_path, capsys):
    import argparse

    from v2g_ros.commands import train as command

    parser = argparse.ArgumentParser()
    command.add_arguments(parser)
    foreign = tmp_path / "training_state.pt"
    torch.save({"format": "something.else"}, foreign)
    assert command.run(parser.parse_args(["--resume", str(foreign), "--out", str(tmp_path / "out"),
                                          "--no-progress", "--no-figures"])) == 2
    error = capsys.readouterr().err
    assert error == f"v2g train: --resume {foreign}: not a v2g_ros.training_state file\n"


@pytest.mark.parametrize("value", [0, -5, float("inf"), float("nan"), "often"])
def test_checkpoint_interval_must_be_a_positive_finite_number(value):
    with pytest.raises(TrainConfigError, match=r"key 'checkpoint_every_s' = .*must be (a positive finite number|finite)"):
        train_config_from_dict({"checkpoint_every_s": value})


def test_checkpoint_interval_default_is_the_yaml_one():
    assert load_train_config().checkpoint_every_s == TrainConfig().checkpoint_every_s == 120.0
    with pytest.raises(TrainConfigError, match=r"key 'checkpoint_every' = 500: unknown key"):
        train_config_from_dict({"checkpoint_every": 500})


def test_action_reference_is_checked_against_the_observation():
    assert train_config_from_dict({"observation": "scale_free", "action_reference": "flat_load"}).action_reference == "flat_load"
    with pytest.raises(TrainConfigError, match=r"key 'action_reference' = 'flat_load'.*needs observation: scale_free"):
        train_config_from_dict({"action_reference": "flat_load"})
    with pytest.raises(TrainConfigError, match=r"key 'action_reference' = 'valley'.*must be one of"):
        train_config_from_dict({"observation": "scale_free", "action_reference": "valley"})
    assert load_train_config(Path(__file__).resolve().parents[2] / "config" / "train_flat.yaml").action_reference == "flat_load"
    assert (load_train_config(Path(__file__).resolve().parents[2] / "config" / "train_deadline.yaml").action_reference
            == "deadline_flat")
