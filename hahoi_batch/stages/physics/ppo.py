"""Residual PD controller trained with PPO + GAE over the worlds of one ``HOIEnv``.

The policy outputs a residual a (D hinge dofs) around the reference: the environment drives its PD
targets to q_target = q_ref + alpha * clip(a, -1, 1) (``PPOConfig.action_alpha``), so a = 0 is plain
PD replay of the reference. Networks, rates and batch sizes are ``PPOConfig``'s (paper numbers):

* actor: MLP obs -> action mean (``actor_hidden``, ``activation``) and a learnable log standard
  deviation per action (Gaussian policy, ``init_log_std``); critic: a separate MLP obs -> value;
* observations are normalised by running mean / variance (of the training worlds' observations)
  and clipped to +-``obs_clip``;
* reference state initialisation: a world starts each episode in the reference state at a random
  frame; episodes end at termination (``HOIEnv.terminated``: body / object error, fallen root,
  value bootstrapped with 0), at the end of the reference or after ``episode_length`` steps
  (truncation: value bootstrapped with the critic's estimate of the final observation);
* every iteration collects ``horizon`` steps of all worlds, computes GAE (``gamma``,
  ``gae_lambda``) and runs ``epochs`` passes of shuffled minibatches of ``minibatch_size``
  transitions; clipped surrogate loss for the actor, squared error to the GAE returns for the
  critic, one Adam optimiser per network (``actor_lr``, ``critic_lr``), gradient norms clipped to
  ``max_grad_norm``.

Several sequences train together: a ``HOIEnv`` whose worlds are grouped by sequence, S groups of
W = ``worlds_per_sequence`` consecutive worlds (world i belongs to sequence i // W); one policy is
shared (the observation holds the reference, so it conditions on the sequence). With W >= 2 and
``stop_on_success``, world 0 of each group is a *monitor*: it replays the policy mean from the first
frame over the whole reference (no episode-length cut), does not train, and when every sequence's
monitor has reached the end without termination a full deterministic rollout confirms success and
training stops.

Checkpoints are plain state dicts (tensors, numbers, strings) written atomically (temporary file +
``os.replace``) as ``ckpt-NNNNNNNN.pt``; they load with ``torch.load(path, weights_only=True)``. A
trainer given a checkpoint directory resumes from the latest checkpoint there (networks, optimisers,
observation statistics, counters, random generator); the environments restart from fresh resets.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from hahoi_batch.stages.physics.config import PhysicsConfig
from hahoi_batch.stages.physics.env import HOIEnv

CHECKPOINT_RE = re.compile(r"^ckpt-(\d{8})\.pt$")
CHECKPOINT_FORMAT = "hahoi-ppo-1"

_ACTIVATIONS = {"gelu": nn.GELU, "elu": nn.ELU, "relu": nn.ReLU, "tanh": nn.Tanh}


# --- building blocks ------------------------------------------------------------------------------


def mlp(in_dim: int, hidden: tuple[int, ...], out_dim: int, activation: str, out_gain: float = 1.0) -> nn.Sequential:
    """in_dim -> hidden... (each followed by ``activation``) -> out_dim (linear). Orthogonal
    initialisation (gain sqrt(2) on hidden layers, ``out_gain`` on the output), zero biases."""
    layers: list[nn.Module] = []
    dims = [in_dim, *hidden]
    for a, b in zip(dims[:-1], dims[1:]):
        lin = nn.Linear(a, b)
        nn.init.orthogonal_(lin.weight, math.sqrt(2.0))
        nn.init.zeros_(lin.bias)
        layers += [lin, _ACTIVATIONS[activation]()]
    out = nn.Linear(dims[-1], out_dim)
    nn.init.orthogonal_(out.weight, out_gain)
    nn.init.zeros_(out.bias)
    layers.append(out)
    return nn.Sequential(*layers)


class GaussianPolicy(nn.Module):
    """Diagonal Gaussian over actions: mean = MLP(obs) (obs_dim -> action_dim), std = exp(log_std)
    with a learnable, state-independent log_std (action_dim,)."""

    def __init__(self, obs_dim: int, action_dim: int, hidden: tuple[int, ...], activation: str, init_log_std: float):
        super().__init__()
        # a small output layer: the initial policy is close to a = 0 (PD replay of the reference)
        self.mean = mlp(obs_dim, hidden, action_dim, activation, out_gain=0.01)
        self.log_std = nn.Parameter(torch.full((action_dim,), float(init_log_std)))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """(B, obs_dim) normalised observations -> (B, action_dim) action means."""
        return self.mean(obs)

    def distribution(self, obs: torch.Tensor) -> torch.distributions.Normal:
        mean = self.mean(obs)
        return torch.distributions.Normal(mean, self.log_std.exp().expand_as(mean))


class RunningMeanStd:
    """Running mean and variance of observations (parallel / Chan et al. batch update).

    mean, var: (obs_dim,) float64 on ``device``; count: number of samples seen (float)."""

    def __init__(self, dim: int, device, clip: float):
        self.mean = torch.zeros(dim, dtype=torch.float64, device=device)
        self.var = torch.ones(dim, dtype=torch.float64, device=device)
        self.count = torch.tensor(1e-4, dtype=torch.float64, device=device)
        self.clip = clip

    def update(self, x: torch.Tensor) -> None:
        """x: (B, dim) samples."""
        x = x.detach().to(torch.float64)
        n = x.shape[0]
        if n == 0:
            return
        b_mean, b_var = x.mean(0), x.var(0, unbiased=False)
        total = self.count + n
        delta = b_mean - self.mean
        self.mean = self.mean + delta * (n / total)
        self.var = (self.var * self.count + b_var * n + delta**2 * self.count * n / total) / total
        self.count = total

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        """(B, dim) -> (B, dim) float32 standardised and clipped to +-clip."""
        y = (x - self.mean.float()) / torch.sqrt(self.var.float() + 1e-8)
        return torch.clamp(y, -self.clip, self.clip)

    def state_dict(self) -> dict:
        return {"mean": self.mean.cpu(), "var": self.var.cpu(), "count": self.count.cpu()}

    def load_state_dict(self, d: dict) -> None:
        dev = self.mean.device
        self.mean, self.var, self.count = (d[k].to(dev, torch.float64) for k in ("mean", "var", "count"))


# --- budget and results ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Budget:
    """Limits of one ``PPOTrainer.train`` call; None falls back to the config
    (``max_iterations``, ``max_env_steps``, ``max_wall_seconds``). Iterations and environment steps
    count from the start of training (resumed runs included), wall seconds from this call."""

    iterations: int | None = None
    env_steps: int | None = None
    wall_seconds: float | None = None


@dataclass
class TrainResult:
    """What a ``train`` call did.

    iterations / env_steps: totals so far (control steps summed over all worlds); wall_seconds: this
    call; solved: a confirmed deterministic rollout succeeded for every sequence (``stop_on_success``);
    solved_at: (iterations, env_steps) when that happened; stop_reason: "solved" | "iterations" |
    "env_steps" | "wall_seconds"; history: one dict per iteration (mean step reward, finished
    episodes' mean return and length, losses, policy std, KL, steps per second).
    """

    iterations: int
    env_steps: int
    wall_seconds: float
    solved: bool
    solved_at: tuple[int, int] | None
    stop_reason: str
    history: list[dict] = field(default_factory=list)


@dataclass
class Rollout:
    """One deterministic rollout (policy mean) from the first frame, for one world per sequence.

    Arrays are (T_max, S, ...) over control steps 0..T_max-1 (frame 0 = the reset state = the
    reference's first frame; T_max = the longest reference); each sequence s is meaningful up to
    its own ``length[s]``. After a termination the rollout simply continues (the simulation keeps
    running under the policy), ``terminated_at[s]`` is the first terminated frame (-1 = never).

    qpos (T, S, 7 + D), object_pose (T, S, 7) position + xyzw, hand_contact (T, S, 2) {0, 1},
    link_pos (T, S, B, 3) [m], body_error / object_error / root_height (T, S) [m], reward (T, S)
    (0 at frame 0), penetration (T, S) deepest humanoid-object penetration [m] (0 when
    ``with_penetration`` was off), length (S,), terminated_at (S,), success (S,) bool; controls
    (T - 1, S, D) the PD targets [rad] applied from frame t to t + 1 (empty when not recorded).
    """

    qpos: np.ndarray
    object_pose: np.ndarray
    hand_contact: np.ndarray
    link_pos: np.ndarray
    body_error: np.ndarray
    object_error: np.ndarray
    root_height: np.ndarray
    reward: np.ndarray
    penetration: np.ndarray
    length: np.ndarray
    terminated_at: np.ndarray
    success: np.ndarray
    controls: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 0), np.float32))


# --- trainer -------------------------------------------------------------------------------------------


class PPOTrainer:
    """PPO on a ``HOIEnv`` whose N = S x ``worlds_per_sequence`` worlds are grouped by sequence.

    checkpoint_dir: resume from its latest checkpoint and write new ones there (None: none).
    tag: identifies what is trained (e.g. the sequence ids); a checkpoint with another tag, network
        layout or observation / action size is refused (ValueError).
    """

    def __init__(
        self,
        env: HOIEnv,
        config: PhysicsConfig | None = None,
        worlds_per_sequence: int | None = None,
        checkpoint_dir: str | os.PathLike | None = None,
        tag: str = "",
    ):
        self.env = env
        self.config = config = config or env.config
        ppo = config.ppo
        N = env.num_envs
        W = int(worlds_per_sequence or N)
        if W < 1 or N % W:
            raise ValueError(f"{N} worlds do not split into groups of worlds_per_sequence = {W}")
        self.worlds_per_sequence, self.num_sequences = W, N // W
        self.device = env.torch_device
        self.obs_dim, self.action_dim = env.obs_dim, env.num_actions
        rows = torch.arange(N, device=self.device)
        monitored = ppo.stop_on_success and W >= 2
        self.is_monitor = (rows % W == 0) & monitored  # (N,) bool
        self.train_ids = rows[~self.is_monitor]
        self.monitor_ids = rows[self.is_monitor]

        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(ppo.seed)
            self.actor = GaussianPolicy(self.obs_dim, self.action_dim, ppo.actor_hidden, ppo.activation, ppo.init_log_std)
            self.critic = mlp(self.obs_dim, ppo.critic_hidden, 1, ppo.activation)
        self.actor.to(self.device)
        self.critic.to(self.device)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=ppo.actor_lr)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=ppo.critic_lr)
        self.obs_norm = RunningMeanStd(self.obs_dim, self.device, ppo.obs_clip)
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(ppo.seed + 1)
        self.iteration = 0
        self.env_steps = 0
        self.solved = False
        self.solved_at: tuple[int, int] | None = None
        self.fingerprint = hashlib.sha256(
            json.dumps(
                {
                    "obs": self.obs_dim,
                    "act": self.action_dim,
                    "actor": list(ppo.actor_hidden),
                    "critic": list(ppo.critic_hidden),
                    "activation": ppo.activation,
                    "tag": tag,
                },
                sort_keys=True,
            ).encode()
        ).hexdigest()
        self.checkpoint_dir = Path(checkpoint_dir) if checkpoint_dir is not None else None
        if self.checkpoint_dir is not None:
            latest = latest_checkpoint(self.checkpoint_dir)
            if latest is not None:
                self.load_checkpoint(latest)
        self._obs: torch.Tensor | None = None

    # --- acting ----------------------------------------------------------------------------------

    @torch.no_grad()
    def act(self, obs: torch.Tensor, deterministic: bool = True) -> torch.Tensor:
        """(N, obs_dim) raw observations -> (N, action_dim) actions (policy mean, or a sample)."""
        x = self.obs_norm.normalize(obs)
        mean = self.actor(x)
        if deterministic:
            return mean
        noise = torch.randn(mean.shape, generator=self.generator, device=self.device)
        return mean + noise * self.actor.log_std.exp()

    def _reset(self, ids: torch.Tensor) -> torch.Tensor:
        """Reset worlds ``ids``: monitors to frame 0, training worlds to a random reference frame in
        [0, T - 2] (reference state initialisation). Returns all observations (N, obs_dim)."""
        env = self.env
        span = (env.ref_len[ids] - 1).clamp(min=1).float()
        u = torch.rand(ids.shape[0], generator=self.generator, device=self.device)
        frames = torch.where(self.is_monitor[ids], 0, (u * span).long())
        return env.reset(ids, frames)

    # --- training ----------------------------------------------------------------------------------

    def train(self, budget: Budget | None = None) -> TrainResult:
        """Run PPO iterations until the budget is spent or (``stop_on_success``) every sequence's
        deterministic rollout succeeds; checkpoints every ``checkpoint_interval`` iterations and
        at the end."""
        ppo = self.config.ppo
        budget = budget or Budget()
        max_it = budget.iterations if budget.iterations is not None else ppo.max_iterations
        max_steps = budget.env_steps if budget.env_steps is not None else ppo.max_env_steps
        max_wall = budget.wall_seconds if budget.wall_seconds is not None else ppo.max_wall_seconds
        start = time.perf_counter()
        history: list[dict] = []
        N = self.env.num_envs
        self._obs = self._reset(torch.arange(N, device=self.device))
        self._ep_return = torch.zeros(N, device=self.device)
        self._ep_len = torch.zeros(N, device=self.device)
        self._monitor_ok = torch.zeros(N, dtype=torch.bool, device=self.device)
        reason = "solved" if self.solved and ppo.stop_on_success else ""
        while not reason:
            if self.iteration >= max_it:
                reason = "iterations"
            elif max_steps is not None and self.env_steps >= max_steps:
                reason = "env_steps"
            elif max_wall is not None and time.perf_counter() - start >= max_wall:
                reason = "wall_seconds"
            if reason:
                break
            t0 = time.perf_counter()
            batch, stats = self._collect()
            stats.update(self._update(batch))
            self.iteration += 1
            self.env_steps += ppo.horizon * N
            stats = {k: float(v) for k, v in stats.items()}  # one host sync per iteration
            stats["iteration"] = self.iteration
            stats["steps_per_s"] = ppo.horizon * N / max(time.perf_counter() - t0, 1e-9)
            history.append(stats)
            if ppo.stop_on_success and self.monitor_ids.numel() and bool(self._monitor_ok[self.monitor_ids].all()):
                if bool(self.rollout(with_penetration=False).success.all()):
                    self.solved, self.solved_at, reason = True, (self.iteration, self.env_steps), "solved"
                else:  # the monitors saw an older policy: keep training
                    self._obs = self._reset(torch.arange(N, device=self.device))
                    for t in (self._monitor_ok, self._ep_return, self._ep_len):
                        t.zero_()
            if self.checkpoint_dir is not None and (reason or self.iteration % ppo.checkpoint_interval == 0):
                self.save_checkpoint()
        if self.checkpoint_dir is not None and self.iteration and latest_checkpoint(self.checkpoint_dir) != self._checkpoint_path():
            self.save_checkpoint()
        return TrainResult(
            iterations=self.iteration,
            env_steps=self.env_steps,
            wall_seconds=time.perf_counter() - start,
            solved=self.solved,
            solved_at=self.solved_at,
            stop_reason=reason,
            history=history,
        )

    def _collect(self) -> tuple[dict, dict]:
        """``horizon`` steps of every world. Returns the training worlds' transitions (H, M, ...)
        with M = len(train_ids) (normalised obs, actions, log-probs, values, rewards, dones,
        bootstrap values) and per-iteration statistics."""
        env, ppo = self.env, self.config.ppo
        H, N = ppo.horizon, env.num_envs
        obs_buf = torch.empty(H, N, self.obs_dim, device=self.device)
        act_buf = torch.empty(H, N, self.action_dim, device=self.device)
        logp_buf = torch.empty(H, N, device=self.device)
        val_buf = torch.empty(H + 1, N, device=self.device)
        rew_buf = torch.empty(H, N, device=self.device)
        done_buf = torch.empty(H, N, device=self.device)
        finished_return = torch.zeros((), device=self.device)
        finished_len = torch.zeros((), device=self.device)
        finished = torch.zeros((), device=self.device)
        obs = self._obs
        train = ~self.is_monitor
        std = self.actor.log_std.exp()
        with torch.no_grad():
            for t in range(H):
                self.obs_norm.update(obs[self.train_ids])
                x = self.obs_norm.normalize(obs)
                mean = self.actor(x)
                noise = torch.randn(mean.shape, generator=self.generator, device=self.device)
                action = torch.where(train[:, None], mean + noise * std, mean)
                obs_buf[t], act_buf[t] = x, action
                logp_buf[t] = torch.distributions.Normal(mean, std).log_prob(action).sum(-1)
                val_buf[t] = self.critic(x).squeeze(-1)
                next_obs, reward, terminated, truncated = env.step(action)
                at_end = env.frame >= env.ref_len - 1
                truncated = torch.where(self.is_monitor, at_end & ~terminated, truncated)
                # truncation: bootstrap with the value of the final observation
                v_final = self.critic(self.obs_norm.normalize(next_obs)).squeeze(-1)
                rew_buf[t] = reward + ppo.gamma * v_final * truncated.float()
                done = terminated | truncated
                done_buf[t] = done.float()
                self._ep_return += reward
                self._ep_len += 1
                ended = done & train
                finished_return += (self._ep_return * ended).sum()
                finished_len += (self._ep_len * ended).sum()
                finished += ended.sum()
                self._monitor_ok |= self.is_monitor & truncated
                self._ep_return = torch.where(done, 0.0, self._ep_return)
                self._ep_len = torch.where(done, 0.0, self._ep_len)
                ids = done.nonzero().squeeze(1)
                obs = self._reset(ids) if ids.numel() else next_obs
            self.obs_norm.update(obs[self.train_ids])
            val_buf[H] = self.critic(self.obs_norm.normalize(obs)).squeeze(-1)
        self._obs = obs
        ids = self.train_ids
        batch = {
            "obs": obs_buf[:, ids],
            "action": act_buf[:, ids],
            "logp": logp_buf[:, ids],
            "value": val_buf[:, ids],
            "reward": rew_buf[:, ids],
            "done": done_buf[:, ids],
        }
        n = finished.clamp(min=1)
        stats = {
            "mean_reward": rew_buf[:, ids].mean(),
            "episodes": finished,
            "episode_return": finished_return / n,
            "episode_length": finished_len / n,
        }
        return batch, stats

    def _gae(self, reward: torch.Tensor, value: torch.Tensor, done: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """GAE over (H, M): reward, done (H, M), value (H + 1, M) -> advantages, returns (H, M)."""
        ppo = self.config.ppo
        adv = torch.zeros_like(reward)
        last = torch.zeros_like(reward[0])
        for t in reversed(range(reward.shape[0])):
            keep = 1.0 - done[t]
            delta = reward[t] + ppo.gamma * value[t + 1] * keep - value[t]
            last = delta + ppo.gamma * ppo.gae_lambda * keep * last
            adv[t] = last
        return adv, adv + value[:-1]

    def _update(self, batch: dict) -> dict:
        """``epochs`` x shuffled minibatches of PPO on one rollout; returns mean losses etc."""
        ppo = self.config.ppo
        adv, ret = self._gae(batch["reward"], batch["value"], batch["done"])
        flat = {
            "obs": batch["obs"].reshape(-1, self.obs_dim),
            "action": batch["action"].reshape(-1, self.action_dim),
            "logp": batch["logp"].reshape(-1),
            "adv": adv.reshape(-1),
            "ret": ret.reshape(-1),
        }
        flat["adv"] = (flat["adv"] - flat["adv"].mean()) / (flat["adv"].std() + 1e-8)
        M = flat["obs"].shape[0]
        size = min(ppo.minibatch_size, M)
        count = M // size
        sums = {k: torch.zeros((), device=self.device) for k in ("policy_loss", "value_loss", "kl", "clip_fraction")}
        for _ in range(ppo.epochs):
            perm = torch.randperm(M, generator=self.generator, device=self.device)
            for k in range(count):
                mb = perm[k * size : (k + 1) * size]
                dist = self.actor.distribution(flat["obs"][mb])
                logp = dist.log_prob(flat["action"][mb]).sum(-1)
                log_ratio = logp - flat["logp"][mb]
                ratio = log_ratio.exp()
                a = flat["adv"][mb]
                surrogate = torch.min(ratio * a, torch.clamp(ratio, 1.0 - ppo.clip_ratio, 1.0 + ppo.clip_ratio) * a)
                policy_loss = -surrogate.mean() - ppo.entropy_coef * dist.entropy().sum(-1).mean()
                self.actor_opt.zero_grad(set_to_none=True)
                policy_loss.backward()
                nn.utils.clip_grad_norm_(self.actor.parameters(), ppo.max_grad_norm)
                self.actor_opt.step()

                value_loss = 0.5 * ((self.critic(flat["obs"][mb]).squeeze(-1) - flat["ret"][mb]) ** 2).mean()
                self.critic_opt.zero_grad(set_to_none=True)
                value_loss.backward()
                nn.utils.clip_grad_norm_(self.critic.parameters(), ppo.max_grad_norm)
                self.critic_opt.step()
                with torch.no_grad():
                    sums["policy_loss"] += policy_loss.detach()
                    sums["value_loss"] += value_loss.detach()
                    sums["kl"] += ((ratio - 1.0) - log_ratio).mean()
                    sums["clip_fraction"] += ((ratio - 1.0).abs() > ppo.clip_ratio).float().mean()
        n = max(ppo.epochs * count, 1)
        out = {k: v / n for k, v in sums.items()}
        out["policy_std"] = self.actor.log_std.detach().exp().mean()
        return out

    # --- rollout -----------------------------------------------------------------------------------

    @torch.no_grad()
    def rollout(self, with_penetration: bool = True, pd_replay: bool = False) -> Rollout:
        """Reset every world to its reference's first frame and run the policy mean over the whole
        reference (no episode-length cut); record world 0 of each sequence (see ``Rollout``).
        ``with_penetration`` reads the solver's contacts on the host each step (slower);
        ``pd_replay`` replaces the policy by a = 0 (PD replay of the reference, the baseline)."""
        env = self.env
        N, W, S = env.num_envs, self.worlds_per_sequence, self.num_sequences
        rec = torch.arange(S, device=self.device) * W
        T = int(env.ref_len.max())
        length = env.ref_len[rec].cpu().numpy().astype(np.int64)
        obs = env.reset(torch.arange(N, device=self.device), torch.zeros(N, dtype=torch.long, device=self.device))
        keys = ("qpos", "object_pose", "hand_contact", "link_pos", "body_error", "object_error", "root_height", "reward", "terminated")
        out: dict[str, list] = {k: [] for k in keys}
        penetration = np.zeros((T, S))

        def record(reward, terminated):
            out["qpos"].append(env.humanoid_q[rec].clone())
            out["object_pose"].append(env.object_pose[rec].clone())
            out["hand_contact"].append(env.hand_contact[rec].clone())
            out["link_pos"].append(env.link_pose[rec, :, :3].clone())
            out["body_error"].append(env.body_error()[rec])
            out["object_error"].append(env.object_error()[rec])
            out["root_height"].append(env.link_pose[rec, 0, 2].clone())
            out["reward"].append(reward[rec])
            out["terminated"].append(terminated[rec])

        zeros = torch.zeros(N, device=self.device)
        record(zeros, env.terminated())
        if with_penetration:
            penetration[0] = env.human_object_penetration()[rec.cpu().numpy()]
        controls = []
        for t in range(1, T):
            action = torch.zeros(N, self.action_dim, device=self.device) if pd_replay else self.act(obs)
            obs, reward, terminated, _ = env.step(action)
            controls.append(env.target_q[rec].clone())  # what the PD drives held from t - 1 to t
            record(reward, terminated)
            if with_penetration:
                penetration[t] = env.human_object_penetration()[rec.cpu().numpy()]
        arr = {k: torch.stack(v).cpu().numpy() for k, v in out.items()}
        term = arr.pop("terminated").astype(bool)  # (T, S)
        valid = np.arange(T)[:, None] < length[None]
        term &= valid
        terminated_at = np.where(term.any(0), term.argmax(0), -1)
        return Rollout(
            **arr,
            penetration=penetration,
            length=length,
            terminated_at=terminated_at,
            success=terminated_at < 0,
            controls=torch.stack(controls).cpu().numpy().astype(np.float32) if controls else np.zeros((0, S, self.action_dim), np.float32),
        )

    # --- checkpoints -------------------------------------------------------------------------------

    def _checkpoint_path(self) -> Path:
        return self.checkpoint_dir / f"ckpt-{self.iteration:08d}.pt"

    def state_dict(self) -> dict:
        """Plain state (tensors on the CPU, numbers, strings): loads with ``weights_only=True``."""

        def cpu(sd):
            return {k: (v.detach().cpu() if torch.is_tensor(v) else v) for k, v in sd.items()}

        def opt_cpu(sd):
            return {"state": {k: cpu(v) for k, v in sd["state"].items()}, "param_groups": sd["param_groups"]}

        return {
            "format": CHECKPOINT_FORMAT,
            "fingerprint": self.fingerprint,
            "iteration": int(self.iteration),
            "env_steps": int(self.env_steps),
            "solved": bool(self.solved),
            "solved_at": list(self.solved_at) if self.solved_at else [],
            "actor": cpu(self.actor.state_dict()),
            "critic": cpu(self.critic.state_dict()),
            "actor_opt": opt_cpu(self.actor_opt.state_dict()),
            "critic_opt": opt_cpu(self.critic_opt.state_dict()),
            "obs_norm": self.obs_norm.state_dict(),
            "generator": self.generator.get_state(),
        }

    def load_state_dict(self, state: dict) -> None:
        if state.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"not a {CHECKPOINT_FORMAT} checkpoint (format {state.get('format')!r})")
        if state["fingerprint"] != self.fingerprint:
            raise ValueError("checkpoint was written for other sequences or another network / observation layout")
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        self.obs_norm.load_state_dict(state["obs_norm"])
        self.generator.set_state(state["generator"])
        self.iteration, self.env_steps = int(state["iteration"]), int(state["env_steps"])
        self.solved = bool(state["solved"])
        self.solved_at = tuple(state["solved_at"]) if state["solved_at"] else None

    def save_checkpoint(self) -> Path:
        """Write ``ckpt-<iteration>.pt`` atomically into the checkpoint directory and delete all
        but the newest ``checkpoint_keep``. Returns its path."""
        if self.checkpoint_dir is None:
            raise ValueError("no checkpoint directory")
        self.checkpoint_dir.mkdir(parents=True, exist_ok=True)
        path = self._checkpoint_path()
        tmp = path.with_name(f".tmp-{os.getpid()}-{path.name}")
        try:
            torch.save(self.state_dict(), tmp)
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
        for old in list_checkpoints(self.checkpoint_dir)[: -self.config.ppo.checkpoint_keep]:
            old.unlink(missing_ok=True)
        return path

    def load_checkpoint(self, path: str | os.PathLike) -> None:
        self.load_state_dict(torch.load(path, map_location="cpu", weights_only=True))


def list_checkpoints(directory: str | os.PathLike) -> list[Path]:
    """Checkpoint files in ``directory``, oldest (lowest iteration) first."""
    d = Path(directory)
    if not d.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in d.iterdir() if (m := CHECKPOINT_RE.match(p.name))]
    return [p for _, p in sorted(found)]


def latest_checkpoint(directory: str | os.PathLike) -> Path | None:
    """The newest checkpoint in ``directory``, or None."""
    found = list_checkpoints(directory)
    return found[-1] if found else None
