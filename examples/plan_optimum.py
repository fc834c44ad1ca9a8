"""Load a scenario, plan its exact optimum and draw it: the Python API in a few cells.

Run it as a script, or cell by cell (``# %%``) in VS Code / Jupyter (jupytext)::

    python examples/plan_optimum.py                        # the paper scenario
    python examples/plan_optimum.py my.toml --out my.png   # any scenario file (docs/model.md section 2)
"""

# %% Settings: a builtin scenario name or a scenario file, and where to draw the figure.
import argparse

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("scenario", nargs="?", default="paper", help="builtin name or scenario TOML file")
parser.add_argument("--out", default="optimum.png", help="figure to write (.png)")
parser.add_argument("--force", action="store_true", help="overwrite an existing figure")
args, _ = parser.parse_known_args()  # known args only: a notebook kernel passes its own

# %% The scenario and its true world (city, nodes, channel; tables of every lattice step).
import skyharvest as sh

scenario = sh.load_scenario(args.scenario)
world = scenario.world()
print(f"{scenario.source}: city {scenario.city.name} ({len(scenario.city.boxes)} buildings, "
      f"{scenario.city.size[0]:g} x {scenario.city.size[1]:g} m), {world.n_nodes} nodes "
      f"({int(world.known.sum())} anchors), lattice {world.lattice.shape[0]} x {world.lattice.shape[1]}, "
      f"battery {world.battery:g}")

# %% The exact optimum by dynamic programming over (lattice position, battery).
from skyharvest.world import ACTION_NAMES

plan = sh.optimal_plan(world)
print(f"optimal expected data: {plan.expected_data:.4f} bits/s/Hz over {len(plan.actions)} steps")
print("actions:", " ".join(ACTION_NAMES[a] for a in plan.actions))
hovers = {}
for a, (x, y) in zip(plan.actions, plan.trajectory[:-1]):
    if a == 0:
        hovers[(x, y)] = hovers.get((x, y), 0) + 1
for (x, y), n in hovers.items():
    print(f"hovers {n} steps at ({x:g}, {y:g})")

# %% Any flight can be scored the same way: here the plan itself, flown under the safety controller.
flight = sh.fly(world, plan.actions)
assert abs(flight.expected_data - plan.expected_data) <= 1e-9 * plan.expected_data
print(f"flown: {flight.expected_data:.4f} bits/s/Hz, overridden steps: {sum(flight.overridden)}")

# %% The figure (the paper's Fig. 2 style): city shaded by height, nodes, the optimal trajectory.
from skyharvest.plotting import save_figure, world_figure

fig = world_figure(world, plan.trajectory, title=f"optimum: {plan.expected_data:.4f} bits/s/Hz")
save_figure(fig, args.out, overwrite=args.force)
print(f"figure: {args.out}")
