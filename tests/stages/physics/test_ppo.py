"""PPO residual controller on Warp's CPU device: GAE, one update, checkpoints and resume, the
deterministic rollout, and (slow) learning against PD replay of the reference.

Small networks and a few worlds keep this on CPU budgets; the defaults stay the paper's numbers.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from hahoi_batch.stages.physics.config import PhysicsConfig
from hahoi_batch.stages.physics.ppo import Budget, PPOTrainer, latest_checkpoint, list_checkpoints
from hahoi_batch.stages.physics.stage import build_env, prepare
from hahoi_batch.synth.motion import SynthSpec, generate

SMALL = {
    "ppo": {
        "num_envs": 3,
        "actor_hidden": [32, 32],
        "critic_hidden": [32, 32],
        "minibatch_size": 8,
        "epochs": 2,
        "actor_lr": 1e-3,
        "checkpoint_interval": 1,
    }
}


def _config(**ppo) -> PhysicsConfig:
    return PhysicsConfig.model_validate({"ppo": {**SMALL["ppo"], **ppo}})


@pytest.fixture(scope="module")
def lift_problem(anny):
    seq = generate(SynthSpec.from_dict({"seed": 1, "motion": "lift", "object": "box", "frames": 24}), anny)
    return prepare(seq, anny, _config())


@pytest.fixture(scope="module")
def env(lift_problem):
    return build_env([lift_problem], _config())


def _params(module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in module.parameters()]


def test_paper_defaults():
    ppo = PhysicsConfig().ppo
    assert (ppo.gamma, ppo.gae_lambda, ppo.horizon, ppo.minibatch_size, ppo.epochs, ppo.num_envs, ppo.episode_length) == (
        0.95, 0.95, 8, 256, 5, 512, 150
    )
    assert ppo.actor_hidden == ppo.critic_hidden == (2048, 2048, 1024, 1024, 512) and ppo.activation == "gelu"
    assert (ppo.actor_lr, ppo.critic_lr) == (5e-6, 1e-4)


def test_gae_matches_a_direct_computation(env):
    trainer = PPOTrainer(env, _config(gamma=0.9, gae_lambda=0.8))
    g = torch.Generator().manual_seed(0)
    H, M = 6, 4
    reward = torch.rand(H, M, generator=g)
    value = torch.rand(H + 1, M, generator=g)
    done = (torch.rand(H, M, generator=g) < 0.3).float()
    adv, ret = trainer._gae(reward, value, done)
    expected = np.zeros((H, M))
    for m in range(M):
        for t in range(H):
            total, scale = 0.0, 1.0
            for k in range(t, H):  # sum_k (gamma lambda)^(k-t) delta_k, cut at the first done
                delta = reward[k, m] + 0.9 * value[k + 1, m] * (1 - done[k, m]) - value[k, m]
                total += scale * float(delta)
                if done[k, m]:
                    break
                scale *= 0.9 * 0.8
            expected[t, m] = total
    np.testing.assert_allclose(adv.numpy(), expected, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(ret, adv + value[:-1])


def test_update_changes_parameters_and_counts_steps(env):
    trainer = PPOTrainer(env, _config())
    assert trainer.is_monitor.tolist() == [True, False, False]  # world 0 replays the policy mean
    actor0, critic0 = _params(trainer.actor), _params(trainer.critic)
    result = trainer.train(Budget(iterations=2))
    assert result.iterations == 2 and result.stop_reason == "iterations"
    assert result.env_steps == 2 * trainer.config.ppo.horizon * env.num_envs
    assert len(result.history) == 2
    for h in result.history:
        assert all(np.isfinite(float(v)) for v in h.values())
    assert any(not torch.equal(a, b) for a, b in zip(actor0, _params(trainer.actor)))
    assert any(not torch.equal(a, b) for a, b in zip(critic0, _params(trainer.critic)))
    assert trainer.obs_norm.count > 2 * trainer.config.ppo.horizon  # statistics of the training worlds
    assert trainer.train(Budget(env_steps=1)).stop_reason == "env_steps"  # already spent
    assert trainer.train(Budget(iterations=10**6, wall_seconds=1e-9)).stop_reason == "wall_seconds"


def test_reference_state_initialisation(env):
    trainer = PPOTrainer(env, _config())
    torch.manual_seed(0)
    frames = []
    for _ in range(20):
        trainer._reset(torch.arange(env.num_envs))
        frames.append(env.frame.clone())
    frames = torch.stack(frames)  # (20, N)
    assert (frames[:, 0] == 0).all()  # the monitor always starts at the first frame
    train = frames[:, 1:]
    T = int(env.ref_len[0])
    assert train.min() >= 0 and train.max() <= T - 2 and len(train.unique()) > 5


def test_checkpoint_round_trip_and_resume(env, tmp_path):
    a = PPOTrainer(env, _config(checkpoint_keep=2), checkpoint_dir=tmp_path, tag="lift")
    a.train(Budget(iterations=3))
    files = list_checkpoints(tmp_path)
    assert [f.name for f in files] == ["ckpt-00000002.pt", "ckpt-00000003.pt"]  # the newest 2 kept
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".tmp")]
    state = torch.load(latest_checkpoint(tmp_path), weights_only=True)  # plain tensors and numbers
    assert state["iteration"] == 3 and state["env_steps"] == a.env_steps

    b = PPOTrainer(env, _config(checkpoint_keep=2), checkpoint_dir=tmp_path, tag="lift")
    assert (b.iteration, b.env_steps) == (a.iteration, a.env_steps)
    for x, y in zip(_params(a.actor) + _params(a.critic), _params(b.actor) + _params(b.critic)):
        torch.testing.assert_close(x, y)
    torch.testing.assert_close(a.obs_norm.mean, b.obs_norm.mean)
    assert torch.equal(a.generator.get_state(), b.generator.get_state())
    # the optimiser state travels too: the same next update from both
    a.train(Budget(iterations=4))
    b.train(Budget(iterations=4))
    for x, y in zip(_params(a.actor), _params(b.actor)):
        torch.testing.assert_close(x, y)
    assert latest_checkpoint(tmp_path).name == "ckpt-00000004.pt"
    with pytest.raises(ValueError, match="other sequences"):
        PPOTrainer(env, _config(), checkpoint_dir=tmp_path, tag="another batch")


def test_deterministic_rollout(env):
    trainer = PPOTrainer(env, _config())
    r1 = trainer.rollout()
    r2 = trainer.rollout()
    T = int(env.ref_len.max())
    D = env.num_dofs
    assert r1.qpos.shape == (T, 1, 7 + D) and r1.object_pose.shape == (T, 1, 7)
    assert r1.link_pos.shape == (T, 1, env.num_links, 3) and r1.hand_contact.shape == (T, 1, 2)
    assert r1.length.tolist() == [T] and r1.success.dtype == bool
    np.testing.assert_allclose(r1.qpos[0, 0], env.ref_qpos[0, 0].numpy(), atol=1e-6)  # frame 0 = reset state
    np.testing.assert_allclose(r1.qpos, r2.qpos, atol=1e-5)  # policy mean: reproducible
    assert np.isfinite(r1.penetration).all() and (r1.penetration >= 0).all()


def _clip(problem, start: int, stop: int):
    ref = problem.reference
    return dataclasses.replace(
        problem, reference=type(ref)(**{f.name: getattr(ref, f.name)[start:stop] for f in dataclasses.fields(ref)})
    )


@pytest.mark.slow
def test_ppo_beats_pd_replay_on_a_short_lift(anny):
    """The learning test: on a short synthetic lift clip (approach and squat down to the box, 32
    frames), PPO raises the deterministic rollout's return and lowers its tracking error compared
    with PD replay of the reference (a = 0, i.e. alpha = 0).

    Sized for 2 CPU cores (~5 min): small networks, 64 worlds, 30 iterations, a sharper pose kernel
    (the paper's scale is flat at centimetre errors) and softened leg PD gains, so that PD replay
    sags into the squat by several centimetres and the residual has something to correct within
    ~15k transitions (with the default gains the humanoid tracks this clip to ~5 cm on PD alone and
    PPO needs more samples than a CPU test can afford). Measured here: return 20.34 -> 21.19, body
    error 0.0883 -> 0.0800 m after 30 iterations (2026-12-15). In the fresh venv of 2026-12-17
    (numpy 2.4.6; torch, warp, newton and mujoco-warp at the versions of before) the same code,
    commit d58c85d as well as later ones, gives body error 0.0887 -> 0.0866 m: the error margin is
    now 1 mm (the return margin is unchanged)."""
    config = PhysicsConfig.model_validate(
        {
            "humanoid": {"kp_load_per_kg": 3.0},
            "reward": {"scale_pose": 100.0},
            "ppo": {
                "num_envs": 64,
                "actor_hidden": [128, 128],
                "critic_hidden": [128, 128],
                "actor_lr": 1e-4,
                "critic_lr": 1e-3,
                "minibatch_size": 128,
                "init_log_std": -1.6,
                "stop_on_success": False,
            },
        }
    )
    seq = generate(SynthSpec.from_dict({"seed": 0, "motion": "lift", "object": "box", "frames": 60}), anny)
    problem = _clip(prepare(seq, anny, config), 0, 32)
    env = build_env([problem], config)
    trainer = PPOTrainer(env, config)
    replay = trainer.rollout(with_penetration=False, pd_replay=True)
    trainer.train(Budget(iterations=30))
    learned = trainer.rollout(with_penetration=False)
    assert replay.success[0] and learned.success[0]
    ret = lambda r: float(r.reward[1:, 0].sum())  # noqa: E731
    err = lambda r: float(r.body_error[:, 0].mean())  # noqa: E731
    assert ret(learned) > ret(replay) + 0.4, (ret(replay), ret(learned))
    assert err(learned) < err(replay) - 0.001, (err(replay), err(learned))
