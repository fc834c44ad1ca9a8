"""Model-aided training with any Gymnasium agent: learn the world from a few random flights, train a
Stable-Baselines3 agent (DQN or PPO) inside the *learned* world, then fly its greedy policy in the *true*
world and score it against the exact DP optimum (docs/model.md section 8).

    python examples/sb3_learned_world.py                                    # paper, 5 flights, DQN
    python examples/sb3_learned_world.py paper --algo ppo --timesteps 100000 --seed 1
    python examples/sb3_learned_world.py my.toml --flights 3 --timesteps 2000 --json

Only the random flights are real episodes; everything the agent learns from afterwards is simulated.
Needs stable-baselines3 (``pip install stable-baselines3``, in skyharvest's dev extra).
"""

import argparse
import json

import gymnasium as gym
import numpy as np

import skyharvest as sh
from skyharvest.agents.features import ObsEncoder


class OneHotLattice(gym.ObservationWrapper):
    """The env's (x/Lx, y/Ly, battery/b_max) as one-hot row, column and battery: the encoding our own DQN
    uses (a small MLP fits it far faster than the raw three numbers)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.encode = ObsEncoder(env.unwrapped.world, "onehot-battery")
        self.observation_space = gym.spaces.Box(0.0, 1.0, shape=(self.encode.dim,), dtype=np.float32)

    def observation(self, obs):
        return self.encode(obs)


def make_env(world, penalty: float) -> gym.Env:
    # reward="expected": the step's expected data E[C] in this world (no shadowing to average out)
    return OneHotLattice(gym.make("skyharvest/DataHarvest-v0", world=world, penalty=penalty, reward="expected"))


def make_agent(algo: str, env: gym.Env, timesteps: int, seed: int):
    from stable_baselines3 import DQN, PPO

    if algo == "dqn":
        return DQN("MlpPolicy", env, seed=seed, learning_rate=1e-3, buffer_size=50_000, batch_size=64,
                   learning_starts=min(1000, timesteps // 4), gamma=0.99, train_freq=1, gradient_steps=1,
                   target_update_interval=500, exploration_fraction=0.4, exploration_final_eps=0.02,
                   policy_kwargs={"net_arch": [120, 120]}, verbose=0)
    n_steps = max(64, min(1024, timesteps // 4))
    return PPO("MlpPolicy", env, seed=seed, n_steps=n_steps, batch_size=min(64, n_steps), gamma=0.99,
               ent_coef=0.01, policy_kwargs={"net_arch": [120, 120]}, verbose=0)


def greedy_actions(model, world, penalty: float) -> list[int]:
    """The actions the agent chooses, deterministically, flying the given world from v_I to v_F."""
    env = make_env(world, penalty)
    obs, _ = env.reset(seed=0)
    chosen, done = [], False
    while not done:
        a = int(model.predict(obs, deterministic=True)[0])
        chosen.append(a)
        obs, _, done, _, _ = env.step(a)
    return chosen


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scenario", nargs="?", default="paper", help="builtin name or scenario TOML file")
    p.add_argument("--flights", type=int, default=5, help="real random safe flights to learn the world from")
    p.add_argument("--algo", choices=["dqn", "ppo"], default="dqn")
    p.add_argument("--timesteps", type=int, default=60_000, help="environment steps in the learned world")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args()
    import torch

    torch.set_num_threads(1)  # small networks: one thread is fastest, and fair to a shared machine

    scenario = sh.load_scenario(args.scenario)
    # 1) Real flights in the true world, then the channel and the unknown nodes learned from them.
    learned = sh.run_pipeline(scenario, args.flights, args.seed)
    learned_world = learned.world()
    # 2) Any Gymnasium agent trains inside the learned world: here Stable-Baselines3.
    env = make_env(learned_world, scenario.penalty)
    model = make_agent(args.algo, env, args.timesteps, args.seed)
    model.learn(total_timesteps=args.timesteps)
    # 3) Its greedy flight in the true world, scored against the true optimum.
    true_world = scenario.world()
    flight = sh.fly(true_world, greedy_actions(model, true_world, scenario.penalty))
    optimum = sh.optimal_plan(true_world).expected_data
    out = {"scenario": scenario.source, "algo": args.algo, "real_flights": args.flights,
           "timesteps_in_learned_world": args.timesteps, "seed": args.seed,
           "localization_error_m": [float(e) for e in learned.report.errors_m],
           "learned_world_optimum": sh.optimal_plan(learned_world).expected_data,
           "expected_data": flight.expected_data, "optimum": optimum, "score": flight.expected_data / optimum,
           "overridden_steps": int(sum(flight.overridden))}
    if args.json:
        print(json.dumps(out))
    else:
        errs = ", ".join(f"{e:.2f}" for e in out["localization_error_m"])
        print(f"learned the world from {args.flights} real flights (localization errors {errs} m)")
        print(f"{args.algo.upper()} trained {args.timesteps} steps in the learned world")
        print(f"greedy flight in the true world: {flight.expected_data:.3f} of {optimum:.3f} bits/s/Hz, "
              f"score {out['score']:.3f} ({out['overridden_steps']} steps overridden by the safety controller)")


if __name__ == "__main__":
    main()
