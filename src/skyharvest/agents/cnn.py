"""The map-based Q-network (after Bayerlein et al. 2020): conv layers on a global and a local map.

Input ``[p, scalars...]``: the UAV's lattice cell and its scalar inputs (the battery). The per-cell
maps are fixed for a run, so they are held as non-persistent buffers (shared by the online and target
networks, never in a state_dict) and looked up by cell; only the weights are learned and saved.

Speed without changing the function: a batch computes each distinct state once (replayed batches
repeat states), and the conv features and their share of the first dense layer once per distinct cell,
adding the scalars' share per state (the first layer is one ``nn.Linear`` on [map features, scalars],
its weight used in two slices).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def _unique_rows(key: torch.Tensor):
    """Distinct keys, the index of one row holding each, and each row's distinct key."""
    keys, inv = torch.unique(key, return_inverse=True)
    first = torch.empty(len(keys), dtype=torch.long).scatter_(0, inv, torch.arange(len(key)))
    return keys, first, inv


def _conv_stack(channels: int, layers: int, kernels: int, kernel_size: int) -> nn.Sequential:
    mods, c = [], channels
    for _ in range(layers):
        mods += [nn.Conv2d(c, kernels, kernel_size), nn.ReLU()]  # 'valid' convolutions, as in the paper
        c = kernels
    return nn.Sequential(*mods, nn.Flatten())


class MapQNetwork(nn.Module):
    def __init__(self, local: torch.Tensor | None, global_: torch.Tensor | None, n_scalars: int = 1,
                 n_actions: int = 5, conv_layers: int = 2, conv_kernels: int = 16, kernel_size: int = 3,
                 hidden: tuple[int, ...] = (256, 256, 256)):
        super().__init__()
        if local is None and global_ is None:
            raise ValueError("the map network needs a local map, a global map or both")
        self.branches = nn.ModuleDict()
        width = n_scalars
        for name, maps in (("local", local), ("global", global_)):
            if maps is None:
                continue
            self.register_buffer(f"{name}_maps", torch.as_tensor(maps, dtype=torch.float32), persistent=False)
            _, c, h, w = maps.shape
            if min(h, w) - conv_layers * (kernel_size - 1) < 1:
                raise ValueError(f"{name} map of {h} x {w} cells is too small for {conv_layers} "
                                 f"{kernel_size} x {kernel_size} convolutions")
            self.branches[name] = _conv_stack(c, conv_layers, conv_kernels, kernel_size)
            width += conv_kernels * (h - conv_layers * (kernel_size - 1)) * (w - conv_layers * (kernel_size - 1))
        if not hidden:
            raise ValueError("the map network needs at least one dense layer")
        self.n_map_features = width - n_scalars
        self.first = nn.Linear(width, hidden[0])  # on [map features, scalars]
        layers, d = [nn.ReLU()], hidden[0]
        for units in hidden[1:]:
            layers += [nn.Linear(d, units), nn.ReLU()]
            d = units
        layers.append(nn.Linear(d, n_actions))
        self.head = nn.Sequential(*layers)

    def map_features(self, cells: torch.Tensor) -> torch.Tensor:
        """Flattened conv features of the global and local maps of lattice cells."""
        return torch.cat([branch(getattr(self, f"{name}_maps")[cells]) for name, branch in self.branches.items()],
                         dim=-1)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        # Replayed batches repeat states: rows are told apart by cell and scalars (one key when there is a
        # single scalar in [0, 1], as the battery is: cell * 3 + b never collides, b = 1 included;
        # row-wise unique otherwise).
        if obs.shape[-1] == 2:
            _, first, state_of = _unique_rows(obs[:, 0].double() * 3 + obs[:, 1].double())
            states = obs[first]
        else:
            states, state_of = torch.unique(obs, dim=0, return_inverse=True)
        cells, cell_of = torch.unique(states[:, 0].long(), return_inverse=True)
        k = self.n_map_features
        w = self.first.weight
        per_cell = F.linear(self.map_features(cells), w[:, :k], self.first.bias)
        return self.head(per_cell[cell_of] + F.linear(states[:, 1:], w[:, k:]))[state_of]
