"""Our DQN against Stable-Baselines3's DQN on the paper scenario: throughput and sample efficiency.

    .venv/bin/python benchmarks/bench_dqn_sb3.py [--seeds 0 1 2] [--episodes 400] [--workers 2] [--quick]

Both learners see the same features: the Gymnasium env wrapped in an ``ObservationWrapper`` that applies
our ``ObsEncoder('onehot-battery')`` (one-hot lattice column + row + one-hot battery, a Box of that
dimension). Same network (2 hidden x 120 ReLU), batch 64, Adam lr 1e-3, gamma 0.99, gradient-norm clip
10, one torch thread.

1. Throughput, best of a few repeats:
   (a) gradient steps/s on a pre-filled replay buffer (10,000 random-action transitions):
       ``DQNAgent.update(sample_union(...))`` vs SB3 ``model.train(gradient_steps=N, batch_size=64)``
       (both include drawing the minibatch; repeats interleaved). Also ours on pre-drawn minibatches (the
       network step alone) and ours along today's training path, ``simulate.update_from`` (the buffers hold
       raw observations, encoded when a minibatch is drawn), and SB3 given Adam(fused=True), like-for-like
       when our DQNAgent uses the fused Adam (the JSON records both optimisers' settings);
   (b) end-to-end training loop from scratch, learning_starts 256, 4 gradient steps per env step:
       ``StandardDQN.real_episode`` (updates_per_step=4) vs ``model.learn`` (train_freq=1, gradient_steps=4),
       SB3 stock and with Adam(fused=True).
2. Sample efficiency: real episodes to 95 % of the DP optimum, per seed, for our standard DQN
   (``train(scenario, 'dqn', seed, E, TrainConfig(dqn=DQNConfig(updates_per_step=4)))``) and for SB3's
   DQN scored the same way after every real episode (its greedy policy flown in the true world through
   ``greedy_rollout`` / ``evaluate_actions``). Runs go to a pool of ``--workers`` processes.

Prints markdown tables; writes ``benchmarks/results/dqn_sb3.json`` atomically (temporary file, then
``os.replace``). Nothing is asserted.

Mapping of our schedules onto SB3's (documented in the JSON too):
- epsilon: ours is eps_f + (1 - eps_f) exp(-kappa t), t in episodes (kappa 0.01, eps_f 0.02); SB3 decays
  linearly in env steps from 1 to eps_f over ``exploration_fraction * total_timesteps`` steps. We pick a
  linear horizon of 2 / kappa = 200 episodes, which gives the same total excess exploration
  (integral of eps - eps_f over episodes: (1 - eps_f)/kappa = 98 episode-units for both), and convert
  episodes to steps with a nominal episode length of 26 steps: the mean length of SB3's episodes measured
  in a first full run of this benchmark (26.05 steps over 3 seeds x 400 episodes; episodes last between
  battery/2 = 20 and battery = 40 steps, the optimal flight 30). total_timesteps = E * 40 + 1, an upper
  bound on the steps of E episodes (the callback stops training after episode E), so
  exploration_fraction = 200 * 26 / (E * 40 + 1). The JSON records the realised episode lengths and the
  exploration rate at every episode end.
- target network: ours copies every 5 episodes; SB3 every ``target_update_interval`` env steps = 5 * 26.
- SB3 explores with uniform random actions for its first ``learning_starts`` steps; ours is
  epsilon-greedy from the start (epsilon ~ 0.92-1.0 over the first 256 steps).
- loss: ours is the mean squared TD error, SB3's DQN the Huber (smooth L1) loss; kept as SB3 ships it.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))
import harness  # noqa: E402 (the benchmarks' shared harness, beside this file)

DEFAULT_OUT = harness.RESULTS / "dqn_sb3.json"

ENCODING = "onehot-battery"
NOMINAL_EPISODE_STEPS = 26  # SB3's measured mean episode length on the paper scenario (episodes last 20..40)
FILL = 10_000  # transitions in the pre-filled buffers of benchmark 1(a)


# ---------------------------------------------------------------------------------------------------
# Shared pieces.
# ---------------------------------------------------------------------------------------------------
def _torch_one_thread():
    import torch

    torch.set_num_threads(1)
    return torch


def make_encoded_env_class():
    import gymnasium as gym
    from gymnasium import spaces

    class EncodedObs(gym.ObservationWrapper):
        """The env with our ObsEncoder applied to every observation (a Box of the encoder's dimension)."""

        def __init__(self, env, encoder):
            super().__init__(env)
            self.encoder = encoder
            self.observation_space = spaces.Box(0.0, 1.0, shape=(encoder.dim,), dtype=np.float32)

        def observation(self, obs):
            return self.encoder(obs)

    return EncodedObs


def make_sb3_env(world, penalty: float, encoder):
    import gymnasium as gym

    import skyharvest  # noqa: F401  (registers the env id)
    from skyharvest.env import ENV_ID

    return make_encoded_env_class()(gym.make(ENV_ID, world=world, penalty=penalty, reward="sampled"), encoder)


def sb3_settings(episodes: int, battery_steps_max: int, kappa: float) -> dict:
    """SB3 DQN keyword arguments (JSON-friendly) matched to our DQNConfig, and the learn() budget."""
    total = episodes * battery_steps_max + 1
    horizon_episodes = 2.0 / kappa
    return {
        "policy": "MlpPolicy",
        "learning_rate": 1e-3,
        "buffer_size": 50_000,
        "learning_starts": 256,
        "batch_size": 64,
        "tau": 1.0,
        "gamma": 0.99,
        "train_freq": 1,
        "gradient_steps": 4,
        "target_update_interval": 5 * NOMINAL_EPISODE_STEPS,
        "exploration_initial_eps": 1.0,
        "exploration_final_eps": 0.02,
        "exploration_fraction": horizon_episodes * NOMINAL_EPISODE_STEPS / total,
        "max_grad_norm": 10.0,
        "policy_kwargs": {"net_arch": [120, 120], "activation_fn": "torch.nn.ReLU"},
        "device": "cpu",
        "total_timesteps": total,
        "exploration_horizon_steps": horizon_episodes * NOMINAL_EPISODE_STEPS,
        "exploration_horizon_episodes_nominal": horizon_episodes,
    }


def make_sb3_model(env, seed: int, settings: dict, fused_adam: bool = False, **override):
    """SB3's DQN with ``settings``; ``fused_adam`` passes Adam(fused=True), for a like-for-like timing
    when our DQNAgent uses the fused Adam (the sample-efficiency runs use SB3 as it ships)."""
    from torch import nn
    from stable_baselines3 import DQN

    s = {**settings, **override}
    extra = {"optimizer_kwargs": {"fused": True}} if fused_adam else {}
    kw = {k: s[k] for k in ("learning_rate", "buffer_size", "learning_starts", "batch_size", "tau", "gamma",
                            "train_freq", "gradient_steps", "target_update_interval", "exploration_initial_eps",
                            "exploration_final_eps", "exploration_fraction", "max_grad_norm", "device")}
    return DQN(s["policy"], env, policy_kwargs={"net_arch": list(s["policy_kwargs"]["net_arch"]),
                                                 "activation_fn": nn.ReLU, **extra},
               seed=seed, verbose=0, **kw)


def n_params(module) -> int:
    return int(sum(p.numel() for p in module.parameters()))


def code_fingerprint() -> dict:
    """git HEAD and a hash of every source file the benchmark runs (others edit them concurrently)."""
    import hashlib
    import subprocess

    import skyharvest

    root = Path(skyharvest.__file__).resolve().parent
    # The modules a training run loads (cli.py and plotting.py are not).
    files = sorted([f for f in root.glob("*.py") if f.name not in ("cli.py", "plotting.py")]
                   + list(root.glob("agents/*.py")))
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True).stdout.strip()
    except OSError:
        head = None
    return {"git_head": head,
            "files": {str(f.relative_to(root.parent)): hashlib.sha256(f.read_bytes()).hexdigest()[:16] for f in files}}


# ---------------------------------------------------------------------------------------------------
# 1. Throughput.
# ---------------------------------------------------------------------------------------------------
def _fill_ours(buf, env, encoder, n: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    while len(buf) < n:
        a = int(rng.integers(0, 5))
        nxt, r, term, _, _ = env.step(a)
        buf.add(encoder(obs), a, r, encoder(nxt), term)
        obs = env.reset()[0] if term else nxt


def bench_throughput(world, penalty: float, settings: dict, n_grad: int, e2e_steps: int, repeats: int) -> dict:
    torch = _torch_one_thread()
    from skyharvest.agents.buffers import ReplayBuffer, sample_union
    from skyharvest.settings import DQNConfig, TrainConfig
    from skyharvest.agents.dqn import DQNAgent
    from skyharvest.agents.features import ObsEncoder
    from skyharvest.agents.train import RunContext, StandardDQN
    from skyharvest.env import DataHarvestEnv
    from skyharvest.scenario import load_scenario

    out: dict = {"n_grad": n_grad, "e2e_target_steps": e2e_steps, "repeats": repeats, "fill": FILL}
    encoder = ObsEncoder(world, ENCODING)
    cfg = DQNConfig()

    # (a) pure gradient steps on a pre-filled buffer --------------------------------------------
    # Ours three ways: DQNAgent.update on minibatches drawn from a buffer of *encoded* transitions (the
    # same work as SB3's train step), on minibatches drawn beforehand (the network step alone), and the
    # path the training loops take today when the buffers hold raw observations (draw, encode, update).
    agent = DQNAgent(encoder.dim, cfg, seed=0)
    env = DataHarvestEnv(world, penalty=penalty, reward="sampled")
    buf = ReplayBuffer(cfg.buffer_size, encoder.dim)
    _fill_ours(buf, env, encoder, FILL, seed=0)
    raw_buf = ReplayBuffer(cfg.buffer_size, 3)
    _fill_ours(raw_buf, env, lambda o: np.asarray(o, np.float32), FILL, seed=0)
    batches = [sample_union([buf], cfg.batch_size, agent.rng) for _ in range(500)]
    try:
        from skyharvest.agents.dqn_method import update_from
    except ImportError:
        update_from = None

    def rate(fn, n):
        t = time.perf_counter()
        fn(n)
        return n / (time.perf_counter() - t)

    def ours_updates(n):
        for _ in range(n):
            agent.update(sample_union([buf], cfg.batch_size, agent.rng))

    def ours_presampled(n):
        for i in range(n):
            agent.update(batches[i % len(batches)])

    def ours_training_path(n):
        for _ in range(n):
            update_from(agent, [raw_buf], encoder)

    def ours_draws(n):
        for _ in range(n):
            sample_union([buf], cfg.batch_size, agent.rng)

    sb_env = make_sb3_env(world, penalty, encoder)
    model = make_sb3_model(sb_env, 0, settings, learning_starts=10**9)  # collect only, never train
    model.learn(total_timesteps=FILL)
    assert model.replay_buffer.size() == FILL and model._n_updates == 0

    def sb3_updates(n):
        model.train(gradient_steps=n, batch_size=64)

    model_f = make_sb3_model(sb_env, 0, settings, fused_adam=True, learning_starts=10**9)
    model_f.learn(total_timesteps=FILL)

    def sb3_fused_updates(n):
        model_f.train(gradient_steps=n, batch_size=64)

    def sb3_draws(n):
        for _ in range(n):
            model.replay_buffer.sample(64)

    variants = {"ours": ours_updates, "sb3": sb3_updates, "sb3_fused_adam": sb3_fused_updates,
                "ours_presampled": ours_presampled,
                "ours_draws": ours_draws, "sb3_draws": sb3_draws}
    if update_from is not None:
        variants["ours_training_path"] = ours_training_path
    for fn in variants.values():  # warm up
        fn(200)
    rates = {k: [] for k in variants}
    for _ in range(repeats):  # interleaved, so a burst of load on the machine hits every variant alike
        for k, fn in variants.items():
            rates[k].append(rate(fn, n_grad))

    out["params_ours"] = n_params(agent.q)
    out["params_sb3"] = n_params(model.q_net)
    out["obs_dim"] = int(encoder.dim)
    out["sb3_q_net"] = str(model.q_net.q_net)
    out["ours_q_net"] = str(agent.q.net)
    out["grad_steps_per_s"] = {"ours": max(rates["ours"]), "sb3": max(rates["sb3"]),
                               "ours_all": rates["ours"], "sb3_all": rates["sb3"]}
    out["ours_adam"] = {k: agent.optimizer.defaults.get(k) for k in ("lr", "eps", "foreach", "fused")}
    out["sb3_adam"] = {k: model.policy.optimizer.defaults.get(k) for k in ("lr", "eps", "foreach", "fused")}
    out["grad_steps_per_s_sb3_fused_adam"] = {"best": max(rates["sb3_fused_adam"]), "all": rates["sb3_fused_adam"]}
    out["grad_steps_per_s_presampled_ours"] = {"best": max(rates["ours_presampled"]), "all": rates["ours_presampled"]}
    out["grad_steps_per_s_training_path_ours"] = (
        {"best": max(rates["ours_training_path"]), "all": rates["ours_training_path"],
         "what": "simulate.update_from: draw raw observations, encode obs and next_obs, DQNAgent.update"}
        if "ours_training_path" in rates else None)
    out["minibatch_samples_per_s"] = {"ours": max(rates["ours_draws"]), "sb3": max(rates["sb3_draws"])}
    out["loadavg_after_a"] = list(os.getloadavg())
    print(f"  (a) gradient steps/s: ours {max(rates['ours']):,.0f}  SB3 {max(rates['sb3']):,.0f}", flush=True)

    # (b) end-to-end training loop ----------------------------------------------------------------
    sc = load_scenario("paper")
    tcfg = TrainConfig(dqn=DQNConfig(updates_per_step=4))
    ours_e2e, sb3_e2e, sb3f_e2e = [], [], []
    for r in range(min(3, repeats)):
        ctx = RunContext(sc, 100 + r, tcfg)
        m = StandardDQN(ctx)
        e = 0
        t = time.perf_counter()
        while len(m.real_buffer) < e2e_steps:
            e += 1
            m.real_episode(e)
        dt = time.perf_counter() - t
        steps, grads = len(m.real_buffer), m.agent.gradient_steps
        ours_e2e.append({"seconds": dt, "env_steps": steps, "grad_steps": grads, "episodes": e,
                         "env_steps_per_s": steps / dt, "grad_steps_per_s": grads / dt})

        env = make_sb3_env(ctx.world, ctx.penalty, ObsEncoder(ctx.world, ENCODING))
        for fused, runs in ((False, sb3_e2e), (True, sb3f_e2e)):
            model = make_sb3_model(env, 100 + r, settings, fused_adam=fused)
            t = time.perf_counter()
            model.learn(total_timesteps=e2e_steps)
            dt = time.perf_counter() - t
            steps, grads = int(model.num_timesteps), int(model._n_updates)
            runs.append({"seconds": dt, "env_steps": steps, "grad_steps": grads,
                         "env_steps_per_s": steps / dt, "grad_steps_per_s": grads / dt})
        print(f"  (b) repeat {r}: ours {ours_e2e[-1]['env_steps_per_s']:,.0f} env steps/s, "
              f"SB3 {sb3_e2e[-1]['env_steps_per_s']:,.0f} env steps/s, "
              f"SB3 with fused Adam {sb3f_e2e[-1]['env_steps_per_s']:,.0f} env steps/s", flush=True)
    best = lambda runs: max(runs, key=lambda x: x["env_steps_per_s"])  # noqa: E731
    out["end_to_end"] = {"ours": best(ours_e2e), "sb3": best(sb3_e2e), "sb3_fused_adam": best(sb3f_e2e),
                         "ours_all": ours_e2e, "sb3_all": sb3_e2e, "sb3_fused_adam_all": sb3f_e2e}
    out["torch_threads"] = torch.get_num_threads()
    out["loadavg_after_b"] = list(os.getloadavg())
    return out


# ---------------------------------------------------------------------------------------------------
# 2. Sample efficiency (run in worker processes).
# ---------------------------------------------------------------------------------------------------
def run_ours(seed: int, episodes: int) -> dict:
    _torch_one_thread()
    from skyharvest.settings import DQNConfig, TrainConfig
    from skyharvest.agents.train import train
    from skyharvest.scenario import load_scenario

    code = code_fingerprint()
    t = time.perf_counter()
    res = train(load_scenario("paper"), "dqn", seed, episodes, TrainConfig(dqn=DQNConfig(updates_per_step=4)))
    return {"method": "ours", "seed": seed, "episodes": episodes, "seconds": time.perf_counter() - t, "code": code,
            "optimum": res.optimum, "real_episodes_to_95": res.real_episodes_to_95,
            "scores": [c["score"] for c in res.curve], "expected_data": [c["expected_data"] for c in res.curve],
            "final_actions": res.curve[-1]["actions"]}


def run_sb3(seed: int, episodes: int, settings: dict) -> dict:
    _torch_one_thread()
    from stable_baselines3.common.callbacks import BaseCallback

    from skyharvest.settings import DQNConfig, TrainConfig
    from skyharvest.agents.evaluate import evaluate_actions, greedy_rollout, real_episodes_to
    from skyharvest.agents.features import ObsEncoder
    from skyharvest.agents.train import RunContext
    from skyharvest.scenario import load_scenario

    code = code_fingerprint()
    t0 = time.perf_counter()
    ctx = RunContext(load_scenario("paper"), seed, TrainConfig(dqn=DQNConfig(updates_per_step=4)))
    encoder = ObsEncoder(ctx.world, ENCODING)
    env = make_sb3_env(ctx.world, ctx.penalty, encoder)
    model = make_sb3_model(env, seed, settings)

    class EvalAfterEpisode(BaseCallback):
        """Score the greedy policy after every finished episode.

        SB3 calls ``on_step`` right after ``env.step`` and *before* it stores that transition and runs that
        step's gradient steps. So an episode that ends at step k is scored at step k + 1 (the first step of
        the next episode): by then step k's transition is stored and its 4 gradient steps are done, and
        step k + 1 has changed no weights yet — the same point at which ``train`` scores our DQN.
        """

        def __init__(self):
            super().__init__()
            self.pending = False
            self.episodes = 0
            self.scores, self.expected, self.steps_at_end, self.eps_at_end, self.lengths = [], [], [], [], []
            self._last_end = 0

        def evaluate(self):
            policy = lambda o: self.model.predict(encoder(o), deterministic=True)[0]  # noqa: E731
            ev = evaluate_actions(ctx.world, ctx.safety, greedy_rollout(policy, ctx.world, ctx.safety), ctx.optimum)
            self.scores.append(ev.score)
            self.expected.append(ev.expected_data)
            self.final_actions = ev.actions

        def _on_step(self) -> bool:
            if self.pending:
                self.pending = False
                self.evaluate()
                if self.episodes >= episodes:
                    return False
            if self.locals["dones"][0]:
                self.episodes += 1
                steps = int(self.model.num_timesteps)
                self.lengths.append(steps - self._last_end)
                self._last_end = steps
                self.steps_at_end.append(steps)
                self.eps_at_end.append(float(self.model.exploration_rate))
                self.pending = True
            return True

    cb = EvalAfterEpisode()
    model.learn(total_timesteps=settings["total_timesteps"], callback=cb)
    if cb.pending:  # the budget ran out exactly at an episode's end
        cb.evaluate()
    return {"method": "sb3", "seed": seed, "episodes": cb.episodes, "seconds": time.perf_counter() - t0, "code": code,
            "optimum": ctx.optimum, "real_episodes_to_95": real_episodes_to(cb.scores, 0.95),
            "scores": cb.scores, "expected_data": cb.expected, "final_actions": cb.final_actions,
            "episode_lengths": cb.lengths, "env_steps_at_episode_end": cb.steps_at_end,
            "exploration_rate_at_episode_end": cb.eps_at_end, "grad_steps": int(model._n_updates),
            "target_updates_every_steps": int(model.target_update_interval)}


def _job(args):
    kind, seed, episodes, settings = args
    return run_ours(seed, episodes) if kind == "ours" else run_sb3(seed, episodes, settings)


# ---------------------------------------------------------------------------------------------------
# Report.
# ---------------------------------------------------------------------------------------------------
def _summary(runs: list[dict], episodes: int) -> dict:
    e95 = [r["real_episodes_to_95"] for r in runs]
    reached = [e for e in e95 if e is not None]
    # A run that never settles above 95 % counts as > E: the median then uses E + 1 as its value.
    padded = sorted(e if e is not None else episodes + 1 for e in e95)
    return {"real_episodes_to_95": e95, "reached": f"{len(reached)}/{len(runs)}",
            "median_real_episodes_to_95": float(np.median(padded)) if padded else None,
            "median_is_lower_bound": any(e is None for e in e95),
            "mean_final_score": float(np.mean([r["scores"][-1] for r in runs])),
            "mean_score_last_50": float(np.mean([np.mean(r["scores"][-50:]) for r in runs])),
            "mean_seconds": float(np.mean([r["seconds"] for r in runs]))}


def _fmt_e95(e, episodes):
    return f"> {episodes} (not reached)" if e is None else str(e)


def markdown(result: dict) -> str:
    th, se = result["throughput"], result["sample_efficiency"]
    g = th["grad_steps_per_s"]
    eo, es = th["end_to_end"]["ours"], th["end_to_end"]["sb3"]
    ef = th["end_to_end"]["sb3_fused_adam"]
    gf = th["grad_steps_per_s_sb3_fused_adam"]["best"]
    lines = [
        f"Adam: ours {th['ours_adam']}, SB3 {th['sb3_adam']}", "",
        f"### Throughput (1 torch thread; best of {th['repeats']} for (a), {min(3, th['repeats'])} for (b))", "",
        "| measure | ours | SB3 DQN | ours / SB3 |", "|---|---:|---:|---:|",
        f"| (a) gradient steps/s, pre-filled buffer (incl. minibatch sampling) | {g['ours']:,.0f} | {g['sb3']:,.0f} "
        f"| {g['ours'] / g['sb3']:.2f} |",
        f"| (a) same, SB3 given Adam(fused=True) | {g['ours']:,.0f} | {gf:,.0f} | {g['ours'] / gf:.2f} |",
        f"| (a') ours, network step only (pre-sampled batches) | {th['grad_steps_per_s_presampled_ours']['best']:,.0f} | | |",
        *([f"| (a'') ours, training path today (draw raw obs, encode, update) "
           f"| {th['grad_steps_per_s_training_path_ours']['best']:,.0f} | | |"]
          if th.get("grad_steps_per_s_training_path_ours") else []),
        f"| minibatch draws/s (64 transitions) | {th['minibatch_samples_per_s']['ours']:,.0f} "
        f"| {th['minibatch_samples_per_s']['sb3']:,.0f} | |",
        f"| (b) end-to-end env steps/s (4 gradient steps each) | {eo['env_steps_per_s']:,.0f} "
        f"| {es['env_steps_per_s']:,.0f} | {eo['env_steps_per_s'] / es['env_steps_per_s']:.2f} |",
        f"| (b) same, SB3 given Adam(fused=True) | {eo['env_steps_per_s']:,.0f} | {ef['env_steps_per_s']:,.0f} "
        f"| {eo['env_steps_per_s'] / ef['env_steps_per_s']:.2f} |",
        f"| (b) end-to-end gradient steps/s | {eo['grad_steps_per_s']:,.0f} | {es['grad_steps_per_s']:,.0f} "
        f"| {eo['grad_steps_per_s'] / es['grad_steps_per_s']:.2f} |",
        f"| network parameters | {th['params_ours']:,} | {th['params_sb3']:,} | |",
        "",
        f"### Sample efficiency (paper scenario, {se['episodes']} real episodes per seed)", "",
        "| seed | ours: real episodes to 95 % | SB3: real episodes to 95 % | ours final score | SB3 final score "
        "| ours mean score, last 50 | SB3 mean score, last 50 | ours wall s | SB3 wall s |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    by = {(r["method"], r["seed"]): r for r in se["runs"]}
    for seed in se["seeds"]:
        o, s = by[("ours", seed)], by[("sb3", seed)]
        lines.append(f"| {seed} | {_fmt_e95(o['real_episodes_to_95'], se['episodes'])} "
                     f"| {_fmt_e95(s['real_episodes_to_95'], se['episodes'])} | {o['scores'][-1]:.3f} "
                     f"| {s['scores'][-1]:.3f} | {np.mean(o['scores'][-50:]):.3f} | {np.mean(s['scores'][-50:]):.3f} "
                     f"| {o['seconds']:.0f} | {s['seconds']:.0f} |")
    so, ss = se["summary"]["ours"], se["summary"]["sb3"]
    lines.append(f"| **median** | {so['median_real_episodes_to_95']:g}{' (lower bound)' if so['median_is_lower_bound'] else ''} "
                 f"({so['reached']} reached) | {ss['median_real_episodes_to_95']:g}"
                 f"{' (lower bound)' if ss['median_is_lower_bound'] else ''} ({ss['reached']} reached) "
                 f"| {so['mean_final_score']:.3f} | {ss['mean_final_score']:.3f} | {so['mean_score_last_50']:.3f} "
                 f"| {ss['mean_score_last_50']:.3f} | {so['mean_seconds']:.0f} | {ss['mean_seconds']:.0f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--episodes", type=int, default=400, help="real episodes per seed (default 400)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5, help="throughput (a) repeats; (b) uses min(3, this)")
    ap.add_argument("--grad-steps", type=int, default=3000, help="gradient steps per throughput repeat")
    ap.add_argument("--e2e-steps", type=int, default=3000, help="env steps per end-to-end repeat")
    ap.add_argument("--quick", action="store_true", help="tiny settings, for a smoke test")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = ap.parse_args(argv)
    if args.quick:
        args.seeds, args.episodes, args.repeats, args.grad_steps, args.e2e_steps = [0], 12, 1, 300, 600

    torch = _torch_one_thread()
    import gymnasium
    import stable_baselines3

    import skyharvest.agents.algorithm1  # noqa: F401  (every module the benchmark runs, loaded before hashing)
    import skyharvest.agents.dqn_method  # noqa: F401
    import skyharvest.agents.train  # noqa: F401
    from skyharvest.settings import DQNConfig, TrainConfig
    from skyharvest.scenario import load_scenario

    t_all = time.perf_counter()
    sc = load_scenario("paper")
    world = sc.world()
    ours_cfg = TrainConfig(dqn=DQNConfig(updates_per_step=4))
    settings = sb3_settings(args.episodes, world.battery_half, ours_cfg.dqn.kappa)
    result = {
        **harness.header("bench_dqn_sb3", argv, machine_extra={
            "python": sys.version.split()[0], "loadavg_at_start": list(os.getloadavg()), "torch": torch.__version__,
            "stable_baselines3": stable_baselines3.__version__, "gymnasium": gymnasium.__version__},
            versions_extra={"stable_baselines3": stable_baselines3.__version__, "gymnasium": gymnasium.__version__}),
        "scenario": "paper",
        "observation_encoding": ENCODING,
        "ours_config": ours_cfg.to_dict(),
        "sb3_settings": settings,
        "mapping": {
            "epsilon": "ours eps_f + (1-eps_f) exp(-kappa t), t in episodes; SB3 linear 1 -> eps_f over "
                       "2/kappa episodes (equal integral of eps - eps_f) x nominal 26 steps/episode",
            "target": "ours every 5 episodes; SB3 every 5 x 26 env steps",
            "nominal_episode_steps": NOMINAL_EPISODE_STEPS,
            "loss": "ours MSE, SB3 Huber (smooth L1), left as SB3 ships it",
            "warmup": "SB3 uniform random actions for the first learning_starts steps; ours epsilon-greedy",
            "sb3_scoring": "greedy policy (model.predict deterministic on encoded obs) flown by greedy_rollout "
                           "and scored by evaluate_actions after each real episode, once that episode's last "
                           "transition is stored and its gradient steps are done",
        },
        "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        "code_at_start": code_fingerprint(),
    }

    print("## 1. Throughput", flush=True)
    result["throughput"] = bench_throughput(world, sc.penalty, settings, args.grad_steps, args.e2e_steps,
                                            args.repeats)

    print(f"## 2. Sample efficiency: seeds {args.seeds}, {args.episodes} real episodes, {args.workers} workers",
          flush=True)
    t = time.perf_counter()
    jobs = [(kind, s, args.episodes, settings) for s in args.seeds for kind in ("sb3", "ours")]
    runs = []
    with ProcessPoolExecutor(max_workers=args.workers, mp_context=mp.get_context("spawn")) as pool:
        for r in pool.map(_job, jobs):
            print(f"  {r['method']} seed {r['seed']}: real episodes to 95 % = {r['real_episodes_to_95']}, "
                  f"final score {r['scores'][-1]:.3f}, {r['seconds']:.0f} s", flush=True)
            runs.append(r)
    result["sample_efficiency"] = {
        "seeds": args.seeds, "episodes": args.episodes, "workers": args.workers,
        "wall_seconds": time.perf_counter() - t, "runs": runs,
        "summary": {m: _summary([r for r in runs if r["method"] == m], args.episodes) for m in ("ours", "sb3")},
    }
    sb = [r for r in runs if r["method"] == "sb3"]
    result["sample_efficiency"]["sb3_mean_episode_steps"] = float(np.mean([np.mean(r["episode_lengths"]) for r in sb]))
    result["total_seconds"] = time.perf_counter() - t_all
    result["code_at_end"] = code_fingerprint()
    result["code_changed_during_run"] = (result["code_at_end"] != result["code_at_start"]
                                         or any(r["code"] != result["code_at_start"] for r in runs))
    if result["code_changed_during_run"]:
        print("WARNING: source files changed during the run (see code_at_start / code_at_end)", flush=True)
    result["markdown"] = markdown(result)
    print()
    print(result["markdown"])
    harness.write_json(args.out, result, overwrite=True)
    print(f"\nwrote {args.out} ({result['total_seconds']:.0f} s in all)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
