"""skyharvest: model-aided deep RL for sample-efficient UAV data harvesting (Esrafilian et al.)."""

import gymnasium as _gym

from . import _llvm

__version__ = "0.1.0"

if "skyharvest/DataHarvest-v0" not in _gym.registry:
    _gym.register(id="skyharvest/DataHarvest-v0", entry_point="skyharvest.env:DataHarvestEnv")

_llvm.configure()  # before anyone imports Dr.Jit (Sionna RT): it must not load LLVM 15
