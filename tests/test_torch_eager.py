"""torch.optim without the compiler's import (skyharvest/_torch_eager.py): the channel fit and the DQN's
gradient steps never load torch._dynamo, and the eager step gives the numbers of torch's own step."""

import json
import subprocess
import sys

_PROGRAM = r"""
import json, sys
import numpy as np, torch
from skyharvest import _torch_eager as E
eager = sys.argv[1] == "eager"
torch.manual_seed(0)
net = torch.nn.Sequential(torch.nn.Linear(3, 8), torch.nn.Tanh(), torch.nn.Linear(8, 1)).double()
x = torch.randn(40, 3, dtype=torch.float64)
y = torch.randn(40, 1, dtype=torch.float64)
if eager:
    E.eager_optimizers()
opt = torch.optim.LBFGS(net.parameters(), line_search_fn="strong_wolfe", max_iter=15, history_size=5)
def closure():
    opt.zero_grad()
    loss = ((net(x) - y) ** 2).mean()
    loss.backward()
    return loss
E.step(opt, closure) if eager else opt.step(closure)
lin = torch.nn.Linear(3, 4)
adam = torch.optim.Adam(lin.parameters(), lr=1e-2, amsgrad=True, fused=True)
for i in range(25):
    for p in lin.parameters():
        p.grad = None
    (lin(torch.ones(5, 3) * (i - 12)) ** 2).sum().backward()
    E.step(adam) if eager else adam.step()
adam.load_state_dict(adam.state_dict())
params = [p.detach().double().reshape(-1).tolist() for p in [*net.parameters(), *lin.parameters()]]
print(json.dumps({"dynamo": "torch._dynamo" in sys.modules, "params": params}))
"""


def _run(mode: str) -> dict:
    out = subprocess.run([sys.executable, "-c", _PROGRAM, mode], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_the_eager_step_gives_torchs_numbers_without_loading_the_compiler():
    # catches: _torch_eager.step calling the raw step outside the grad mode torch's wrapper sets (LBFGS's
    # closure then builds no graph: other numbers), or eager_optimizers missing a marker (dynamo loaded)
    plain, eager = _run("plain"), _run("eager")
    assert plain["dynamo"] and not eager["dynamo"]
    assert eager["params"] == plain["params"]


def test_training_runs_never_load_the_compiler(tmp_path):
    # catches: a new optimizer call site (or a torch upgrade) that goes through torch's markers again
    program = (
        "import sys, numpy as np\n"
        "from skyharvest.agents.dqn import DQNAgent\n"
        "from skyharvest.settings import DQNConfig\n"
        "from skyharvest.learn.channel_data import TrainingSet\n"
        "from skyharvest.learn.channel_net import train_channel\n"
        "a = DQNAgent(4, DQNConfig(hidden=(8,)), 0)\n"
        "r = np.random.default_rng(0)\n"
        "o = r.random((16, 4)).astype(np.float32)\n"
        "a.update((o, r.integers(0, 5, 16), r.random(16).astype(np.float32), o, np.zeros(16, np.float32)))\n"
        "a.load_state_dict(a.state_dict())\n"
        "d = np.geomspace(60.0, 500.0, 30)\n"
        "los = np.arange(30) % 2 == 0\n"
        "m = np.where(los, -30 - 22.7 * np.log10(d), -35 - 36.4 * np.log10(d))\n"
        "ts = TrainingSet(distance=d, elevation=np.arcsin(np.sqrt(d**2 - 3600) / d), los=los, mean=m,\n"
        "                 ss=np.zeros(30), count=np.full(30, 4))\n"
        "ch = train_channel(ts, 1.41, 2.24)\n"
        "print('dynamo' if 'torch._dynamo' in sys.modules else 'eager', ch.info['iterations'] > 0)\n"
    )
    out = subprocess.run([sys.executable, "-c", program], capture_output=True, text=True, check=True, cwd=tmp_path)
    assert out.stdout.split() == ["eager", "True"]
