"""The baselines model-aided DQN is compared with: DQNs trained only by real episodes.

- ``dqn``: standard DQN (paper section III) on our one-hot state encoding (``obs_encoding``): the strong
  baseline. ``dqn-raw``: the same on the raw state (x / Lx, y / Ly, b / b_max): the paper's baseline.
- ``map-dqn``: the map-based baseline as the paper compares it (Bayerlein et al. 2020): double DQN with
  conv layers on UAV-centred global and local maps holding the true mixed radio map (perfect knowledge).
- ``map-dqn-mlp``: ablation: the one-hot state plus crops of the radio map, fed to the DQN's MLP.
"""

from __future__ import annotations

import torch

from ..errors import SkyharvestError
from .cnn import MapQNetwork
from .context import RunContext
from .dqn_method import DQNMethod, update_from
from .evaluate import greedy_rollout
from .features import ObsEncoder
from .map_features import MapObsEncoder
from .map_obs import MapObservation, known_city
from .schedules import epsilon


class StandardDQN(DQNMethod):
    """Trained only by real episodes: exploring flights, gradient steps on B after every step.

    ``encoding`` overrides the config's ``obs_encoding`` (``dqn-raw``); ``map_crops`` appends the radio
    map crops of ``map_features`` (``map-dqn-mlp``).
    """

    def __init__(self, ctx: RunContext, encoding: str | None = None, map_crops: bool = False):
        base = ObsEncoder(ctx.world, encoding or ctx.cfg.obs_encoding)
        super().__init__(ctx, MapObsEncoder(ctx.world, base) if map_crops else base)

    def real_episode(self, e: int) -> None:
        cfg, agent = self.agent.cfg, self.agent
        eps = epsilon(self.t, cfg.eps_start, cfg.eps_final, cfg.kappa)
        store = self._store(self.real_buffer)

        def on_step(obs, a, r, next_obs, term, info):
            store(obs, a, r, next_obs, term, info)
            if len(self.real_buffer) >= cfg.learning_starts:
                for _ in range(cfg.updates_per_step):
                    update_from(agent, [self.real_buffer], self.encoder)

        self.ctx.fly_real(lambda o: agent.act(self.encoder(o), eps)[0], on_step)
        self._tick()


class MapDQN(StandardDQN):
    """Bayerlein et al. 2020 on our MDP: DDQN, soft target updates, softmax exploration, map CNN.

    Its settings are ``cfg.map_dqn``; its maps are built once from the true world (perfect knowledge)
    and the city map the UAV is given (``known_city``).
    """

    def __init__(self, ctx: RunContext):
        m = ctx.cfg.map_dqn
        need = m.conv_layers * (m.conv_kernel_size - 1) + 1  # cells per axis the valid convolutions need
        try:  # a small lattice gets a global map padded with outside-the-map blocks
            maps = MapObservation(ctx.world, known_city(ctx.scenario), m.layers, m.local_size, m.global_scaling,
                                  min_global=need)
            local = torch.from_numpy(maps.local) if m.local_map else None  # one tensor, shared by both nets
            glob = torch.from_numpy(maps.global_) if m.global_map else None
            net = lambda: MapQNetwork(local, glob, n_scalars=1, conv_layers=m.conv_layers,  # noqa: E731
                                      conv_kernels=m.conv_kernels, kernel_size=m.conv_kernel_size, hidden=m.hidden)
            DQNMethod.__init__(self, ctx, maps, m, net)  # the map encoder, not StandardDQN's
        except ValueError as err:
            raise SkyharvestError(f"[map_dqn]: {err}") from None

    def evaluation_actions(self) -> list[int]:
        if self.agent.cfg.deployed == "online":
            return self.greedy_chosen()
        target = self.agent.q_target

        def policy(o):
            with torch.no_grad():
                return target(torch.as_tensor(self.encoder(o))).argmax(dim=-1).numpy()

        return greedy_rollout(policy, self.ctx.world, self.ctx.safety)
