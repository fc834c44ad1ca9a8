"""Every setting changes behaviour in some test: a setting the code ignored (read as its default) fails one.

Each test below calls the smallest function that reads a setting, with the setting moved off its
default, and asserts what the setting means (a buffer of 3 keeps the last 3 transitions, a learning rate
of 1e-5 moves no weight further than 1e-5, ...). The learner's flat ``[learning]`` table has many numeric
knobs with no simple closed form on a tiny log: those are checked differentially (the whole learned
result, bit for bit, differs from the default's; the learner is deterministic for a seed), the rest by
meaning. ``test_every_setting_is_in_the_table`` keeps the table below complete.

Table (setting -> test that varies it; ``file::test`` when the test lives elsewhere):

dqn.hidden -> test_dqn_hidden_sets_the_layer_widths
dqn.lr -> test_dqn_lr_bounds_the_first_adam_step
dqn.gamma -> test_dqn_gamma_scales_the_bootstrap
dqn.batch_size -> test_dqn_batch_size_is_the_sample_size
dqn.buffer_size -> test_dqn_buffer_size_keeps_only_the_last_transitions
dqn.target_sync -> test_dqn_target_sync_every_n_episodes
dqn.eps_start -> test_dqn_epsilon_schedule_of_a_real_episode
dqn.eps_final -> test_dqn_epsilon_schedule_of_a_real_episode
dqn.kappa -> test_dqn_epsilon_schedule_of_a_real_episode
dqn.updates_per_step -> test_dqn_gradient_steps_per_real_step
dqn.learning_starts -> test_dqn_gradient_steps_per_real_step
dqn.grad_clip -> test_dqn_grad_clip_shrinks_the_step
dqn.double_dqn -> test_dqn_double_bootstraps_the_online_argmax
dqn.tau -> test_dqn_tau_soft_update
dqn.exploration -> test_dqn_softmax_exploration_and_temperature
dqn.temperature -> test_dqn_softmax_exploration_and_temperature
dqn.amsgrad -> test_dqn_amsgrad_keeps_the_running_maximum
map_dqn.hidden -> test_map_dqn_network_settings
map_dqn.lr -> test_map_dqn_reads_its_own_section
map_dqn.gamma -> test_map_dqn_reads_its_own_section
map_dqn.batch_size -> test_map_dqn_reads_its_own_section
map_dqn.buffer_size -> test_map_dqn_reads_its_own_section
map_dqn.target_sync -> test_map_dqn_reads_its_own_section
map_dqn.eps_start -> test_map_dqn_reads_its_own_section
map_dqn.eps_final -> test_map_dqn_reads_its_own_section
map_dqn.kappa -> test_map_dqn_reads_its_own_section
map_dqn.updates_per_step -> test_map_dqn_reads_its_own_section
map_dqn.learning_starts -> test_map_dqn_reads_its_own_section
map_dqn.grad_clip -> test_map_dqn_reads_its_own_section
map_dqn.double_dqn -> test_map_dqn_reads_its_own_section
map_dqn.tau -> test_map_dqn_reads_its_own_section
map_dqn.exploration -> test_map_dqn_reads_its_own_section
map_dqn.temperature -> test_map_dqn_reads_its_own_section
map_dqn.amsgrad -> test_map_dqn_reads_its_own_section
map_dqn.layers -> test_map_dqn_network_settings
map_dqn.local_map -> test_map_dqn_network_settings
map_dqn.local_size -> test_map_dqn_network_settings
map_dqn.global_map -> test_map_dqn_network_settings
map_dqn.global_scaling -> test_map_dqn_network_settings
map_dqn.conv_layers -> test_map_dqn_network_settings
map_dqn.conv_kernels -> test_map_dqn_network_settings
map_dqn.conv_kernel_size -> test_map_dqn_network_settings
map_dqn.deployed -> test_map_dqn_deployed_online_flies_the_online_net
model.sim_episodes -> test_model_fixed_schedule_runs_sim_episodes
model.sim_schedule -> test_model_fixed_schedule_runs_sim_episodes
model.sim_min_episodes -> test_model_adaptive_schedule_bounds
model.sim_max_episodes -> test_model_adaptive_schedule_bounds
model.sim_tolerance -> test_model_adaptive_schedule_bounds
model.sim_parallel -> test_model_adaptive_schedule_bounds
model.sim_demonstrations -> test_model_demonstrations_off_leave_the_optimum_out
model.gamma -> test_model_gamma_is_the_td_discount
model.sim_sync_steps -> test_model_sim_sync_steps_syncs_the_target
model.sim_batch_size -> test_model_sim_batch_size_and_updates_per_step
model.sim_updates_per_step -> test_model_sim_batch_size_and_updates_per_step
model.sim_reward -> test_model_sim_reward_sampled_and_relabel_off
model.relabel -> test_model_sim_reward_sampled_and_relabel_off
model.first_flight -> test_model_first_flight_random_safe
model.exploration -> test_model_exploration_switch_and_thresholds
model.explore_uncertainty_m -> test_model_exploration_switch_and_thresholds
model.explore_channel_db -> test_model_exploration_switch_and_thresholds
model.plan_samples -> test_model_plan_samples_zero_is_the_most_likely_world
model.in_flight -> test_in_flight.py::test_in_flight_setting_switches_the_flight
model.replan_every -> test_in_flight.py::test_replanning_told_the_truth_flies_the_optimum
model.in_flight_later -> test_in_flight.py::test_after_a_flight_the_default_flies_the_between_flight_optimum
model.in_flight_grid_m -> test_in_flight.py::test_in_flight_settings_reach_the_learner
model.in_flight_model_error_db -> test_in_flight.py::test_in_flight_settings_reach_the_learner
model.in_flight_tempering -> test_in_flight.py::test_in_flight_settings_reach_the_learner
obs_encoding -> test_obs_encoding_sets_the_network_input
learning -> test_learning_table_reaches_the_learner
penalty -> test_penalty_of_settings_and_of_the_scenario
torch_threads -> test_torch_threads_during_training
scenario.safety.penalty -> test_penalty_of_settings_and_of_the_scenario
scenario.channel.sigma_db -> test_shadowing_sigma_sets_the_measured_spread
scenario.map_errors.height_sd -> test_map_errors.py::test_height_noise_keeps_footprints_and_has_the_asked_spread
scenario.map_errors.missing -> test_map_errors.py::test_missing_buildings_are_a_subset_of_the_true_ones
scenario.map_errors.added -> test_map_errors.py::test_phantom_buildings_copy_true_sizes_inside_the_map
scenario.map_errors.seed -> test_map_errors.py::test_seeded_and_each_error_drawn_from_its_own_stream
learning.hidden -> test_channel_network_shape
learning.activations -> test_channel_network_shape
learning.distance_feature -> test_channel_distance_feature_linear
learning.optimizer -> test_channel_adam_runs_exactly_max_iter
learning.max_iter -> test_channel_iteration_budgets
learning.lr -> test_learning_setting_changes_the_result
learning.tolerance -> test_channel_iteration_budgets
learning.history -> test_learning_setting_changes_the_result
learning.inits -> test_channel_inits_trains_that_many_networks
learning.warm_start -> test_channel_warm_start_and_warm_iter
learning.warm_iter -> test_channel_warm_start_and_warm_iter
learning.roughness -> test_learning_setting_changes_the_result
learning.monotone -> test_channel_monotone_penalty_flattens_rising_gain
learning.ordering -> test_channel_ordering_keeps_nlos_below_los
learning.line -> test_channel_line_off_has_no_line
learning.residual -> test_learning_setting_changes_the_result
learning.bin_decades -> test_channel_bin_decades_pools_rows
learning.collocation -> test_learning_setting_changes_the_result
learning.threads -> test_channel_threads_during_the_fit
learning.grid_step -> test_learning_setting_changes_the_result
learning.n_starts -> test_localize_starts
learning.start_separation -> test_localize_starts
learning.zoom -> test_learning_setting_changes_the_result
learning.seed_spread -> test_localize_seed_spread_of_the_swarm
learning.scan_cap -> test_learning_setting_changes_the_result
learning.scan_flip -> test_learning_setting_changes_the_result
learning.robust_zoom -> test_localize_robust_zoom_levels
learning.link_prior -> test_learning_setting_changes_the_result
learning.model_error_radius_m -> test_model_error_radius_zero_is_off
learning.table_step -> test_learning_setting_changes_the_result
learning.posterior_step -> test_learning_setting_changes_the_result
learning.posterior_fine_step -> test_learning_setting_changes_the_result
learning.posterior_fine_half -> test_learning_setting_changes_the_result
learning.posterior_cut -> test_learning_setting_changes_the_result
learning.posterior_cells -> test_learning_setting_changes_the_result
learning.chunk -> test_localize_chunk_bounds_each_evaluation
learning.n_particles -> test_pso_particles_and_iterations_count_evaluations
learning.iterations -> test_pso_particles_and_iterations_count_evaluations
learning.inertia -> test_pso_coefficients_change_the_swarm
learning.cognitive -> test_pso_coefficients_change_the_swarm
learning.social -> test_pso_coefficients_change_the_swarm
learning.max_velocity -> test_pso_max_velocity_bounds_each_move
learning.patience -> test_pso_patience_and_tol_stop_the_swarm
learning.tol -> test_pso_patience_and_tol_stop_the_swarm
learning.joint -> test_joint_off_is_the_anchors_only_recipe
learning.joint_rounds -> test_joint_rounds_confidence_and_tolerance
learning.confident_m -> test_joint_rounds_confidence_and_tolerance
learning.joint_tol_m -> test_joint_rounds_confidence_and_tolerance
learning.misfit_sigma -> test_joint_misfit_sigma_off_keeps_the_shadowing
learning.class_em_rounds -> test_learn_link_class.py::test_a_link_mapped_los_whose_data_say_nlos_is_relabelled
learning.class_prior_error -> test_link_class_settings_from_the_learning_table
learning.class_coupling -> test_link_class_settings_from_the_learning_table
learning.class_radius_m -> test_link_class_settings_from_the_learning_table
learning.los_gain_100m_db -> test_learning_setting_changes_the_result
learning.los_gain_100m_sd -> test_learning_setting_changes_the_result
learning.los_slope_db -> test_learning_setting_changes_the_result
learning.los_slope_sd -> test_learning_setting_changes_the_result
learning.nlos_gain_100m_db -> test_learning_setting_changes_the_result
learning.nlos_gain_100m_sd -> test_learning_setting_changes_the_result
learning.nlos_slope_db -> test_learning_setting_changes_the_result
learning.nlos_slope_sd -> test_learning_setting_changes_the_result
learning.floor_level_db -> test_learning_setting_changes_the_result
learning.floor_slope_db -> test_learning_setting_changes_the_result

Model-aided planning (agents/planning.py) has no setting of its own: it reads ``model.plan_samples`` and
the exploration settings through ``agents/world_model.py``, the reads the model.* tests above exercise;
its in-flight replanning (``model.in_flight`` and the ``in_flight_*`` keys) is tested in test_in_flight.py.
"""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from skyharvest.settings import DQNConfig, MapDQNConfig, ModelAidedConfig, TrainConfig, parse_settings

from conftest import tiny_scenario_dict

TESTS = Path(__file__).parent
SMALL_DQN = {"hidden": [8], "batch_size": 8, "learning_starts": 1, "updates_per_step": 1}


def settings(**sections) -> TrainConfig:
    """A validated TrainConfig; the dqn section starts from SMALL_DQN."""
    data = {k: dict(v) if isinstance(v, dict) else v for k, v in sections.items()}
    data["dqn"] = {**SMALL_DQN, **data.get("dqn", {})}
    return parse_settings(data, "test")


@pytest.fixture(scope="module")
def tiny_sc():
    from skyharvest.scenario import scenario_from_dict

    return scenario_from_dict(tiny_scenario_dict(), origin="tiny")


def context(scenario, cfg: TrainConfig, seed: int = 0):
    from skyharvest.agents.context import RunContext

    return RunContext(scenario, seed, cfg)


def method(name: str, scenario, cfg: TrainConfig, seed: int = 0):
    from skyharvest.agents.registry import make_method

    return make_method(name, context(scenario, cfg, seed))


def params(net) -> list[torch.Tensor]:
    return [p.detach().clone() for p in net.parameters()]


def a_batch(n: int = 16, dim: int = 3, seed: int = 0):
    r = np.random.default_rng(seed)
    return (r.random((n, dim)).astype(np.float32), r.integers(0, 5, n), r.random(n).astype(np.float32),
            r.random((n, dim)).astype(np.float32), np.zeros(n, np.float32))


def fixed_head(net, bias) -> None:
    """Make the MLP's output the constant ``bias`` (last layer's weights zero)."""
    last = [m for m in net.modules() if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.tensor(bias, dtype=last.bias.dtype))


# ---- the table is complete -------------------------------------------------------------------------

def _table() -> dict[str, str]:
    out = {}
    for line in __doc__.splitlines():
        m = re.match(r"^(\S+) -> (\S+)$", line.strip())
        if m:
            out[m.group(1)] = m.group(2)
    return out


def _all_settings() -> list[str]:
    from skyharvest.learn.learner import learning_fields
    from skyharvest.scenario_spec import MapErrorsSpec, SafetySpec

    names = [f"{s}.{f.name}" for s, cls in (("dqn", DQNConfig), ("map_dqn", MapDQNConfig), ("model", ModelAidedConfig))
             for f in dataclasses.fields(cls)]
    names += [f.name for f in dataclasses.fields(TrainConfig) if f.name not in ("dqn", "map_dqn", "model")]
    names += [f"learning.{k}" for k in learning_fields()]
    names += [f"scenario.safety.{k}" for k in SafetySpec.model_fields]
    names += [f"scenario.map_errors.{k}" for k in MapErrorsSpec.model_fields]
    names += ["scenario.channel.sigma_db"]
    return names


def test_every_setting_is_in_the_table():
    table = _table()
    missing = [n for n in _all_settings() if n not in table]
    assert not missing, f"settings with no test in the table of {Path(__file__).name}: {missing}"
    for name, test in table.items():
        if "::" in test:
            file, fn = test.split("::")
            assert re.search(rf"^def {fn}\(", (TESTS / file).read_text(), re.M), f"{name}: {test} not found"
        else:
            assert callable(globals().get(test)), f"{name}: {test} not in this file"
    assert len(table) >= 130  # the tree has this many settings: a table read as empty fails here
    # a setting the table gives to the differential test is one of its cases
    differential = {n for n, t in table.items() if t == "test_learning_setting_changes_the_result"}
    assert differential == {f"learning.{k}" for k, _ in DIFFERENTIAL}


# ---- dqn ----------------------------------------------------------------------------------------------

def test_dqn_hidden_sets_the_layer_widths(tiny_sc):
    m = method("dqn", tiny_sc, settings(dqn={"hidden": [7, 5]}))
    widths = [l.out_features for l in m.agent.q.modules() if isinstance(l, torch.nn.Linear)]
    assert widths == [7, 5, 5]  # two hidden layers, then one value per action


def test_dqn_lr_bounds_the_first_adam_step(tiny_sc):
    # Adam's first step moves each weight by lr (m / sqrt(v) = +-1 for a non-zero gradient)
    m = method("dqn-raw", tiny_sc, settings(dqn={"lr": 1e-5}))
    before = params(m.agent.q)
    m.agent.update(a_batch())
    moved = max(float((a - b).abs().max()) for a, b in zip(params(m.agent.q), before))
    assert 0.5e-5 < moved <= 1.01e-5


def test_dqn_gamma_scales_the_bootstrap(tiny_sc):
    m = method("dqn-raw", tiny_sc, settings(dqn={"gamma": 0.5}))
    fixed_head(m.agent.q_target, [1.0, 2.0, 3.0, 4.0, 10.0])
    y = m.agent.td_target(torch.zeros(4), torch.rand(4, 3), torch.zeros(4))
    np.testing.assert_allclose(y.numpy(), 5.0)  # 0 + 0.5 x max Q_target = 0.5 x 10


def test_dqn_batch_size_is_the_sample_size(tiny_sc):
    from skyharvest.agents.buffers import ReplayBuffer
    from skyharvest.agents.dqn_method import update_from

    m = method("dqn-raw", tiny_sc, settings(dqn={"batch_size": 5}))
    buf = ReplayBuffer(100, 3)
    buf.add(*a_batch(50))
    seen = []
    update = m.agent.update
    m.agent.update = lambda batch: seen.append(len(batch[0])) or update(batch)
    update_from(m.agent, [buf], m.encoder)
    assert seen == [5]


def _record_flight(m):
    """Wrap ``ctx.fly_real`` so every real transition (obs, a, r, next_obs, term) is recorded."""
    seen, fly = [], m.ctx.fly_real

    def fly_real(choose, on_step=None):
        def both(*step):
            seen.append(step[:5])
            if on_step is not None:
                on_step(*step)
        return fly(choose, both)

    m.ctx.fly_real = fly_real
    return seen


def test_dqn_buffer_size_keeps_only_the_last_transitions(tiny_sc):
    m = method("dqn", tiny_sc, settings(dqn={"buffer_size": 3}))
    seen = _record_flight(m)
    m.real_episode(1)
    assert len(seen) > 3 and len(m.real_buffer) == 3
    row = lambda o, a, n: tuple(round(float(v), 5) for v in np.r_[o, a, n])  # noqa: E731
    kept = sorted(row(o, a, n) for o, a, _, n, _ in seen[-3:])
    b = m.real_buffer
    stored = sorted(row(b.obs[i], b.action[i], b.next_obs[i]) for i in range(3))
    assert kept == stored


def test_dqn_target_sync_every_n_episodes(tiny_sc):
    m = method("dqn", tiny_sc, settings(dqn={"target_sync": 3}))
    for step in (1, 2, 3):
        with torch.no_grad():
            for p in m.agent.q.parameters():
                p.add_(1.0)
        m._tick()
        same = all(torch.equal(a, b) for a, b in zip(m.agent.q.parameters(), m.agent.q_target.parameters()))
        assert same == (step == 3), step


def test_dqn_epsilon_schedule_of_a_real_episode(tiny_sc):
    m = method("dqn", tiny_sc, settings(dqn={"eps_start": 0.3, "eps_final": 0.1, "kappa": 0.5}))
    m.t = 2
    seen, act = [], m.agent.act
    m.agent.act = lambda obs, eps: seen.append(eps) or act(obs, eps)
    m.real_episode(3)
    assert seen and all(e == pytest.approx(0.1 + 0.2 * math.exp(-1.0)) for e in seen)


def test_dqn_gradient_steps_per_real_step(tiny_sc):
    m = method("dqn", tiny_sc, settings(dqn={"updates_per_step": 3, "learning_starts": 2}))
    m.real_episode(1)
    n = len(m.real_buffer)  # steps of the episode (the buffer is far from full)
    assert n >= 4 and m.agent.gradient_steps == 3 * (n - 1)  # from the 2nd transition on, 3 each


def test_dqn_grad_clip_shrinks_the_step(tiny_sc):
    # a gradient clipped to norm 1e-12 is far below Adam's eps (1e-8): the step is ~1e-4 lr, not lr
    m = method("dqn-raw", tiny_sc, settings(dqn={"grad_clip": 1e-12}))
    before = params(m.agent.q)
    m.agent.update(a_batch())
    moved = max(float((a - b).abs().max()) for a, b in zip(params(m.agent.q), before))
    assert moved < 1e-3 * m.agent.cfg.lr


def test_dqn_double_bootstraps_the_online_argmax(tiny_sc):
    m = method("dqn-raw", tiny_sc, settings(dqn={"double_dqn": True, "gamma": 1.0}))
    fixed_head(m.agent.q, [0.0, 5.0, 0.0, 0.0, 0.0])  # the online net picks action 1
    fixed_head(m.agent.q_target, [1.0, 2.0, 3.0, 4.0, 10.0])
    y = m.agent.td_target(torch.zeros(3), torch.rand(3, 3), torch.zeros(3))
    np.testing.assert_allclose(y.numpy(), 2.0)  # Q_target(s', 1), not max Q_target = 10


def test_dqn_tau_soft_update(tiny_sc):
    m = method("dqn-raw", tiny_sc, settings(dqn={"tau": 0.25}))
    with torch.no_grad():
        for p in m.agent.q_target.parameters():
            p.add_(0.5)  # target != online
    target0 = params(m.agent.q_target)
    m.agent.update(a_batch())
    for t0, t1, q in zip(target0, params(m.agent.q_target), params(m.agent.q)):
        torch.testing.assert_close(t1, 0.75 * t0 + 0.25 * q)


def test_dqn_softmax_exploration_and_temperature(tiny_sc):
    obs = np.full((3000, 3), 0.5, np.float32)
    hot = method("dqn-raw", tiny_sc, settings(dqn={"exploration": "softmax", "temperature": 1e6}))
    fixed_head(hot.agent.q, [0.2, 0.0, 0.0, 0.0, 0.0])
    counts = np.bincount(hot.agent.act(obs, eps=0.0), minlength=5)
    assert counts.min() > 450  # near uniform (600 each), although eps = 0 and action 0 is greedy
    cold = method("dqn-raw", tiny_sc, settings(dqn={"exploration": "softmax", "temperature": 1e-6}))
    fixed_head(cold.agent.q, [0.2, 0.0, 0.0, 0.0, 0.0])
    assert (cold.agent.act(obs, eps=0.0) == 0).all()  # at T = 0.1 a third would not be action 0


def test_dqn_amsgrad_keeps_the_running_maximum(tiny_sc):
    m = method("dqn-raw", tiny_sc, settings(dqn={"amsgrad": True}))
    m.agent.update(a_batch())
    state = m.agent.optimizer.state[next(m.agent.q.parameters())]
    assert "max_exp_avg_sq" in state


# ---- map_dqn ------------------------------------------------------------------------------------------

MAP_SMALL = {"hidden": [16], "local_size": 5, "batch_size": 8}


def test_map_dqn_reads_its_own_section(tiny_sc):
    """The map agent's DQN settings are map_dqn's, not dqn's: every shared field set off both defaults."""
    shared = {"lr": 1e-4, "gamma": 0.5, "batch_size": 3, "buffer_size": 7, "target_sync": 2, "eps_start": 0.9,
              "eps_final": 0.3, "kappa": 0.2, "updates_per_step": 2, "learning_starts": 5, "grad_clip": 3.0,
              "double_dqn": False, "tau": 0.25, "exploration": "epsilon", "temperature": 0.7, "amsgrad": False}
    assert all(shared[k] != getattr(MapDQNConfig(), k) for k in shared)  # read as map_dqn's defaults, each fails
    m = method("map-dqn", tiny_sc, settings(map_dqn={**MAP_SMALL, **shared}))
    assert {k: getattr(m.agent.cfg, k) for k in shared} == shared  # the one config dqn.py reads from
    assert m.real_buffer.capacity == 7 and m.agent.optimizer.param_groups[0]["lr"] == 1e-4
    assert m.agent.optimizer.param_groups[0]["amsgrad"] is False
    seen, act = [], m.agent.act
    m.agent.act = lambda obs, eps: seen.append(eps) or act(obs, eps)
    m.t = 1
    m.real_episode(2)
    assert seen and all(e == pytest.approx(0.3 + 0.6 * math.exp(-0.2)) for e in seen)
    assert m.agent.gradient_steps == 2 * (len(m.real_buffer) - 4)  # from the 5th transition on


def _convs(branch):
    return [l for l in branch.modules() if isinstance(l, torch.nn.Conv2d)]


@pytest.mark.parametrize("change, check", [
    ({"layers": ["radio", "end"]}, lambda q: _convs(q.branches["local"])[0].in_channels == 2),
    ({"local_map": False}, lambda q: set(q.branches) == {"global"}),
    ({"global_map": False}, lambda q: set(q.branches) == {"local"}),
    ({"local_size": 7}, lambda q: tuple(q.local_maps.shape[-2:]) == (7, 7)),
    # 4 x 4 lattice; 2 valid 3x3 convolutions need 5 blocks: g = 1 needs 3 cells each side -> 7 x 7
    ({"global_scaling": 1}, lambda q: tuple(q.global_maps.shape[-2:]) == (7, 7)),
    ({"conv_layers": 1}, lambda q: len(_convs(q.branches["local"])) == 1),
    ({"conv_kernels": 4}, lambda q: _convs(q.branches["global"])[-1].out_channels == 4),
    ({"conv_kernel_size": 1}, lambda q: _convs(q.branches["local"])[0].kernel_size == (1, 1)),
    ({"hidden": [24, 12]}, lambda q: [l.out_features for l in q.modules() if isinstance(l, torch.nn.Linear)]
     == [24, 12, 5]),
])
def test_map_dqn_network_settings(tiny_sc, change, check):
    m = method("map-dqn", tiny_sc, settings(map_dqn={**MAP_SMALL, **change}))
    assert check(m.agent.q)


def test_map_dqn_global_scaling_default_differs(tiny_sc):
    """The reference for global_scaling = 1 above: the default 3 gives 5 x 5 blocks (so 7 x 7 is the setting)."""
    m = method("map-dqn", tiny_sc, settings(map_dqn=MAP_SMALL))
    assert tuple(m.agent.q.global_maps.shape[-2:]) == (5, 5)


def test_map_dqn_deployed_online_flies_the_online_net(tiny_sc):
    from skyharvest.agents.evaluate import greedy_rollout

    m = method("map-dqn", tiny_sc, settings(map_dqn={**MAP_SMALL, "deployed": "online"}))
    fixed_head(m.agent.q, [0.0, 0.0, 0.0, 0.0, 1.0])  # online: always action 4
    fixed_head(m.agent.q_target, [1.0, 0.0, 0.0, 0.0, 0.0])  # target: always hover
    assert m.evaluation_actions() == greedy_rollout(lambda o: np.full(len(o), 4), m.ctx.world, m.ctx.safety)
    assert set(m.evaluation_actions()) == {4}


# ---- model (Algorithm 1 and model-aided planning) ----------------------------------------------------

FAST_LEARNING = {"hidden": [8], "activations": ["tanh"], "max_iter": 30, "n_particles": 4, "iterations": 3,
                 "posterior_cells": 20}


@pytest.fixture(scope="module")
def tiny_log(tiny_sc):
    from skyharvest.learn.log import MeasurementLog
    from skyharvest.learn.pipeline import fly_random_safe

    log = MeasurementLog.for_scenario(tiny_sc)
    fly_random_safe(tiny_sc.world(), log, 2, 0)
    return log


@pytest.fixture(scope="module")
def learned(tiny_sc, tiny_log):
    """A learner after one update on two random flights, and its most likely world."""
    from skyharvest.learn.learner import WorldLearner

    learner = WorldLearner(tiny_sc, seed=0, config=FAST_LEARNING)
    return learner, learner.update(tiny_log)


def model_aided(tiny_sc, learned, model: dict, dqn: dict | None = None):
    """A model-aided DQN holding the learned world, ready for its simulated phase (``_simulate``)."""
    m = method("model-aided", tiny_sc, settings(dqn=dqn or {}, model={"exploration": "none", **model},
                                                learning=FAST_LEARNING))
    m.world_model.learner, m.learned_world = learned
    return m


def test_model_fixed_schedule_runs_sim_episodes(tiny_sc, learned):
    m = model_aided(tiny_sc, learned, {"sim_schedule": "fixed", "sim_episodes": 3, "sim_parallel": 1,
                                       "sim_min_episodes": 7, "sim_max_episodes": 7},
                    dqn={"eps_start": 0.5, "eps_final": 0.1, "kappa": 0.3})
    seen, act = [], m.agent.act
    m.agent.act = lambda obs, eps: seen.append(eps) or act(obs, eps)
    m._simulate()
    assert m.info["sim_episodes"] == 3 and m.t == 3
    # one episode at a time: its epsilon is eps_final + (eps_start - eps_final) exp(-kappa t), t = 0, 1, 2
    assert sorted(set(seen), reverse=True) == pytest.approx([0.1 + 0.4 * math.exp(-0.3 * t) for t in range(3)])


@pytest.mark.parametrize("model, sims", [
    ({"sim_tolerance": 1 - 1e-9, "sim_min_episodes": 5, "sim_parallel": 2}, 6),  # batches of 2 up to >= 5
    ({"sim_tolerance": 1 - 1e-9, "sim_min_episodes": 1, "sim_parallel": 3}, 3),  # one batch of sim_parallel
    ({"sim_tolerance": 1 - 1e-9, "sim_min_episodes": 0, "sim_parallel": 2}, 0),  # converged before training
    ({"sim_tolerance": 0.0, "sim_min_episodes": 1, "sim_max_episodes": 3, "sim_parallel": 2}, 3),  # 2 + 1
])
def test_model_adaptive_schedule_bounds(tiny_sc, learned, model, sims):
    m = model_aided(tiny_sc, learned, model)
    m._simulate()
    assert m.info["sim_episodes"] == sims
    assert m.info["sim_converged"] == (model["sim_tolerance"] > 0.5)


def test_model_demonstrations_off_leave_the_optimum_out(tiny_sc, learned):
    from skyharvest.planner import optimal_plan

    base = {"sim_min_episodes": 1, "sim_max_episodes": 1, "sim_parallel": 1, "sim_tolerance": 0.0}
    best = optimal_plan(learned[1], context(tiny_sc, settings()).safety).actions
    n = len(best)
    on = model_aided(tiny_sc, learned, base)
    on._simulate()
    assert list(on.sim_buffer.action[:n]) == list(best)  # the reference: the demonstration comes first
    off = model_aided(tiny_sc, learned, {**base, "sim_demonstrations": False})
    off._simulate()
    assert len(off.sim_buffer) == len(on.sim_buffer) - n and list(off.sim_buffer.action[:n]) != list(best)


def test_model_gamma_is_the_td_discount(tiny_sc, learned):
    m = model_aided(tiny_sc, learned, {"gamma": 0.5})
    fixed_head(m.agent.q_target, [1.0, 2.0, 3.0, 4.0, 10.0])
    y = m.agent.td_target(torch.zeros(2), torch.rand(2, m.encoder.dim), torch.zeros(2))
    np.testing.assert_allclose(y.numpy(), 5.0)


def test_model_sim_sync_steps_syncs_the_target(tiny_sc, learned):
    base = {"sim_min_episodes": 2, "sim_max_episodes": 2, "sim_parallel": 2, "sim_tolerance": 0.0}
    dqn = {"target_sync": 1000}
    for sync, equal in ((1, True), (0, False)):
        m = model_aided(tiny_sc, learned, {**base, "sim_sync_steps": sync}, dqn)
        m._simulate()
        assert m.agent.gradient_steps > 2
        same = all(torch.equal(a, b) for a, b in zip(m.agent.q.parameters(), m.agent.q_target.parameters()))
        assert same == equal, sync


def test_model_sim_batch_size_and_updates_per_step(tiny_sc, learned):
    # the simulated phase's gradient steps: sim_updates_per_step per joint step, each on sim_batch_size
    # transitions (not dqn.batch_size / dqn.updates_per_step, which the DQN baselines keep)
    base = {"sim_schedule": "fixed", "sim_episodes": 2, "sim_parallel": 2}
    dqn = {"learning_starts": 0, "batch_size": 5, "updates_per_step": 2}
    steps = {}
    for k in (1, 3):
        m = model_aided(tiny_sc, learned, {**base, "sim_updates_per_step": k, "sim_batch_size": 7}, dqn)
        sizes, update = [], m.agent.update
        m.agent.update = lambda batch: sizes.append(len(batch[0])) or update(batch)
        m._simulate()
        steps[k] = m.agent.gradient_steps
        assert sizes and set(sizes) == {7}
    assert steps[3] == 3 * steps[1] > 0


def _expected_rewards(m, buffer, n):
    from skyharvest.vector_env import VectorHarvest

    vec = VectorHarvest(m.learned_world, 1, m.ctx.penalty, "expected", np.random.default_rng(0))
    p, b = vec.decode(buffer.obs[:n])
    return vec.expected_reward(p, b, buffer.action[:n])


def test_model_sim_reward_sampled_and_relabel_off(tiny_sc, learned):
    base = {"sim_schedule": "fixed", "sim_episodes": 2, "sim_parallel": 2, "relabel": False}
    m = model_aided(tiny_sc, learned, {**base, "sim_reward": "sampled"})
    m._simulate()
    n = len(m.sim_buffer)
    assert np.abs(m.sim_buffer.reward[:n] - _expected_rewards(m, m.sim_buffer, n)).max() > 1e-3  # shadowing drawn
    # relabel off: stale rewards of earlier transitions stay; on (the default) they are recomputed
    for relabel in (False, True):
        m = model_aided(tiny_sc, learned, {**base, "relabel": relabel})
        m.sim_buffer.add(*a_batch(4))
        m.sim_buffer.reward[:4] = -123.0
        m._simulate()
        stale = m.sim_buffer.reward[:4] == -123.0
        assert stale.all() if not relabel else not stale.any()


def test_model_first_flight_random_safe(tiny_sc, learned):
    m = method("model-aided", tiny_sc, settings(model={"first_flight": "random-safe", "exploration": "none"}))
    m._learn = m._simulate = lambda: None
    m.real_episode(1)
    ref = context(tiny_sc, settings())
    expected = ref.fly_random_safe(np.random.default_rng([0, 2]))
    assert list(m.real_buffer.action[: len(m.real_buffer)]) == expected
    greedy = method("model-aided", tiny_sc, settings(model={"exploration": "none"}))
    greedy._learn = greedy._simulate = lambda: None
    greedy.real_episode(1)
    assert list(greedy.real_buffer.action[: len(greedy.real_buffer)]) != expected  # the reference differs


def test_model_exploration_switch_and_thresholds(tiny_sc, learned):
    from skyharvest.agents.world_model import WorldModel

    learner = learned[0]
    u = max(learner.uncertainties)
    c = max(learner.correction.sd_at(100.0, True), learner.correction.sd_at(100.0, False))
    assert u > 0 and c > 0

    def explores(**model):
        wm = WorldModel(context(tiny_sc, settings(model=model, learning=FAST_LEARNING)))
        wm.learner = learner
        wm.plan_exploration()
        return wm.explore_plan is not None

    assert not explores(exploration="none", explore_uncertainty_m=0.0, explore_channel_db=0.0)
    big = 1000.0  # above any uncertainty here
    assert u < big and c < big
    assert explores(explore_uncertainty_m=u / 2, explore_channel_db=big)
    assert not explores(explore_uncertainty_m=2 * u, explore_channel_db=big)
    assert explores(explore_uncertainty_m=big, explore_channel_db=c / 2)
    assert not explores(explore_uncertainty_m=big, explore_channel_db=2 * c)


def test_model_plan_samples_zero_is_the_most_likely_world(tiny_sc, learned):
    from skyharvest.agents.world_model import WorldModel

    learner, most_likely = learned

    def step_data(samples):
        wm = WorldModel(context(tiny_sc, settings(model={"plan_samples": samples}, learning=FAST_LEARNING)))
        wm.learner = learner
        return wm.expected_world(most_likely).step_data

    np.testing.assert_array_equal(step_data(0), most_likely.step_data)
    assert not np.array_equal(step_data(2), most_likely.step_data)


# ---- top level and scenario --------------------------------------------------------------------------

def test_obs_encoding_sets_the_network_input(tiny_sc, learned):
    for name in ("dqn", "model-aided"):
        m = method(name, tiny_sc, settings(obs_encoding="raw"))
        first = next(l for l in m.agent.q.modules() if isinstance(l, torch.nn.Linear))
        assert m.encoder.dim == 3 and first.in_features == 3  # the raw state, not 4 + 4 + 9 one-hot


def test_learning_table_reaches_the_learner(tiny_sc, tiny_log):
    m = method("model-aided-dp", tiny_sc, settings(learning={**FAST_LEARNING, "hidden": [5], "joint": False}))
    learner = m.world_model.learner
    learner.update(tiny_log)
    widths = [l.out_features for l in learner.channel.net.modules() if isinstance(l, torch.nn.Linear)]
    assert widths == [5, 1] and learner.correction is None  # joint = false: the anchors-only recipe


def _override_reward(ctx):
    """Hover until the safety controller overrides; (reward, data) of that step."""
    ctx.real_env.reset(seed=0)
    while True:
        _, r, term, _, info = ctx.real_env.step(0)
        if info["overridden"]:
            return r, info["data"]
        assert not term


def test_penalty_of_settings_and_of_the_scenario(tiny_sc):
    from skyharvest.scenario import scenario_from_dict

    r, data = _override_reward(context(tiny_sc, settings(penalty=7.0)))
    assert r == pytest.approx(data - 7.0)
    d = tiny_scenario_dict()
    d["safety"] = {"penalty": 3.0}
    sc = scenario_from_dict(d, origin="tiny")
    r, data = _override_reward(context(sc, settings()))
    assert r == pytest.approx(data - 3.0)


def test_torch_threads_during_training(tiny_sc, monkeypatch):
    from skyharvest.agents import baselines
    from skyharvest.agents.train import train

    tiny_sc.world()  # numba's OpenMP pool up first: its first launch can reset the OpenMP thread count torch shares
    seen, episode = [], baselines.StandardDQN.real_episode
    monkeypatch.setattr(baselines.StandardDQN, "real_episode",
                        lambda self, e: seen.append(torch.get_num_threads()) or episode(self, e))
    old = torch.get_num_threads()
    torch.set_num_threads(1)  # so that neither this machine's default nor an earlier test is the setting's value
    try:
        train(tiny_sc, "dqn", 0, 1, settings(torch_threads=3))
    finally:
        torch.set_num_threads(old)
    assert seen == [3]


def test_shadowing_sigma_sets_the_measured_spread():
    from skyharvest.scenario import scenario_from_dict

    d = tiny_scenario_dict()
    d["channel"]["los"]["sigma_db"] = d["channel"]["nlos"]["sigma_db"] = 6.0
    world = scenario_from_dict(d, origin="tiny").world()
    rng = np.random.default_rng(0)
    p = world.lattice.start_index
    resid = np.concatenate([world.sample_step(p, 0, rng)[1] - world.mean_gain_db[world.point_index[p, 0]]
                            for _ in range(200)])
    assert 5.6 < resid.std() < 6.4  # 200 x 4 x 3 draws of N(0, 36); the default spreads are 1.4 and 2.2 dB


# ---- learning: the channel network -------------------------------------------------------------------

def learn(log, scenario, **change):
    from skyharvest.learn.joint import learn_jointly
    from skyharvest.learn.learner import learning_config_from_dict

    c = learning_config_from_dict({**FAST_LEARNING, **change})
    return learn_jointly(log, scenario, c.channel, c.localize, c.joint, c.prior, seed=0)


def channel_only(log, scenario, init=None, **change):
    from skyharvest.learn.channel_net import anchor_training_set, train_channel
    from skyharvest.learn.learner import learning_config_from_dict

    c = learning_config_from_dict({**FAST_LEARNING, **change})
    ch = scenario.channel
    return train_channel(anchor_training_set(log, scenario), ch.los.sigma_db, ch.nlos.sigma_db, c.channel, init,
                         c.prior)


def test_channel_network_shape(tiny_sc, tiny_log):
    ch = channel_only(tiny_log, tiny_sc, hidden=[6, 4], activations=["relu", "tanh"])
    mods = list(ch.net.body)
    assert [type(x).__name__ for x in mods] == ["Linear", "ReLU", "Linear", "Tanh", "Linear"]
    assert [x.out_features for x in mods if isinstance(x, torch.nn.Linear)] == [6, 4, 1]


def test_channel_distance_feature_linear(tiny_sc, tiny_log):
    ch = channel_only(tiny_log, tiny_sc, distance_feature="linear")
    assert ch.feature_mean[0] > 30.0  # the mean distance in metres (60 m altitude), not its log10 (< 3)


def test_channel_adam_runs_exactly_max_iter(tiny_sc, tiny_log, monkeypatch):
    steps = []
    step = torch.optim.Adam.step
    monkeypatch.setattr(torch.optim.Adam, "step", lambda self, *a, **k: steps.append(1) or step(self, *a, **k))
    ch = channel_only(tiny_log, tiny_sc, optimizer="adam", max_iter=7)
    assert ch.info["iterations"] == 7 and len(steps) == 7


def test_channel_iteration_budgets(tiny_sc, tiny_log):
    full = channel_only(tiny_log, tiny_sc, max_iter=200)
    assert full.info["iterations"] > 10  # the reference: the budget is used
    assert channel_only(tiny_log, tiny_sc, max_iter=4).info["iterations"] <= 4
    # a loss-change tolerance of 1e9 stops L-BFGS at its first iteration (each restart too)
    assert channel_only(tiny_log, tiny_sc, max_iter=200, tolerance=10.0).info["iterations"] < full.info["iterations"] / 3


def test_channel_inits_trains_that_many_networks(tiny_sc, tiny_log, monkeypatch):
    from skyharvest.learn import channel_net

    made, net = [], channel_net._Net
    monkeypatch.setattr(channel_net, "_Net", lambda *a: made.append(1) or net(*a))
    channel_only(tiny_log, tiny_sc, inits=3)
    assert len(made) == 3


def test_channel_warm_start_and_warm_iter(tiny_sc, tiny_log):
    from skyharvest.learn.learner import WorldLearner

    first = channel_only(tiny_log, tiny_sc)
    warm = channel_only(tiny_log, tiny_sc, init=first, warm_iter=2)
    assert warm.info["warm_start"] and warm.info["iterations"] <= 2
    learner = WorldLearner(tiny_sc, seed=0, config={**FAST_LEARNING, "warm_start": False, "joint": False})
    learner.update(tiny_log)
    learner.update(tiny_log)
    assert learner.channel.info["warm_start"] is False


def test_channel_monotone_penalty_flattens_rising_gain(tiny_sc, tiny_log):
    # without the penalty (and its neighbours) the curve may rise somewhere; with a huge one it may not
    free = channel_only(tiny_log, tiny_sc, monotone=0.0, roughness=0.0, residual=0.0, line=False, max_iter=200)
    tied = channel_only(tiny_log, tiny_sc, monotone=1e6, roughness=0.0, residual=0.0, line=False, max_iter=200)
    from conftest import ground_links

    d, phi = ground_links(np.linspace(1.0, 200.0, 400), 60.0)

    def rise(ch):
        return max(float(np.diff(ch.mean_gain_db(d, phi, np.full(len(d), c))).max()) for c in (True, False))

    assert rise(free) > 0.01 and rise(tied) < rise(free) / 10


def test_channel_line_off_has_no_line(tiny_sc, tiny_log):
    ch = channel_only(tiny_log, tiny_sc, line=False)
    assert not ch.net.line.requires_grad and not ch.net.line.detach().any()


def test_channel_bin_decades_pools_rows(tiny_sc, tiny_log):
    fine = channel_only(tiny_log, tiny_sc, bin_decades=0.0).info["rows"]
    coarse = channel_only(tiny_log, tiny_sc, bin_decades=0.5).info["rows"]
    # log10(d) of a 60 m high link spans < 0.6 decades on this map: at most 2 bins per class
    assert coarse <= 4 < fine


def test_channel_threads_during_the_fit(tiny_sc, tiny_log, monkeypatch):
    from skyharvest.learn import channel_net

    seen, opt = [], channel_net._optimise
    monkeypatch.setattr(channel_net, "_optimise", lambda *a: seen.append(torch.get_num_threads()) or opt(*a))
    channel_only(tiny_log, tiny_sc, threads=2)
    assert seen == [2]


# ---- learning: localization, PSO, joint learning, priors ----------------------------------------------

def fingerprint(fit) -> bytes:
    """The whole learned result as bytes: estimates, posteriors, the channel's curves and its fit."""
    from conftest import ground_links

    d, phi = ground_links(np.linspace(5.0, 200.0, 40), 60.0)
    parts = [fit.channel.mean_gain_db(d, phi, np.full(len(d), c)) for c in (True, False)]
    parts.append([fit.channel.info["objective"], fit.channel.sigma_los, fit.channel.sigma_nlos])
    for e in fit.estimates:
        parts.append([*e.position, e.objective, e.uncertainty_m, e.radius90_m or -1.0, e.tempering])
    if fit.correction is not None:
        parts.append(fit.correction.precision.ravel())
    return b"".join(np.asarray(p, dtype=float).tobytes() for p in parts)


@pytest.fixture(scope="module")
def baseline(tiny_sc, tiny_log):
    return fingerprint(learn(tiny_log, tiny_sc))


DIFFERENTIAL = [
    ("lr", 0.3), ("history", 2), ("roughness", 10.0), ("residual", 100.0), ("collocation", 5),
    ("grid_step", 7.0), ("zoom", [2.0]), ("scan_cap", 0.5), ("scan_flip", 0.1), ("link_prior", 0.3),
    ("table_step", 3.0), ("posterior_step", 5.0), ("posterior_fine_step", 0.25), ("posterior_fine_half", 0.0),
    ("posterior_cut", 0.5), ("posterior_cells", 2),
    ("los_gain_100m_db", -40.0), ("los_gain_100m_sd", 0.01), ("los_slope_db", 0.0), ("los_slope_sd", 0.01),
    ("nlos_gain_100m_db", -40.0), ("nlos_gain_100m_sd", 0.01), ("nlos_slope_db", 0.0), ("nlos_slope_sd", 0.01),
    ("floor_level_db", 5.0), ("floor_slope_db", 20.0),
]


@pytest.mark.parametrize("key, value", DIFFERENTIAL)
def test_learning_setting_changes_the_result(tiny_sc, tiny_log, baseline, key, value):
    from skyharvest.learn.learner import learning_fields

    assert value != learning_fields()[key][1]
    assert fingerprint(learn(tiny_log, tiny_sc, **{key: value})) != baseline


def test_localize_chunk_bounds_each_evaluation(tiny_sc, tiny_log, baseline, monkeypatch):
    from skyharvest.learn.objective import NodeObjective

    sizes, values = [], NodeObjective._values
    monkeypatch.setattr(NodeObjective, "_values", lambda self, c, *a: sizes.append(len(c)) or values(self, c, *a))
    fit = learn(tiny_log, tiny_sc, chunk=7)
    assert max(sizes) == 7 and fingerprint(fit) == baseline  # memory only: the result is the same


def test_pso_particles_and_iterations_count_evaluations(tiny_sc, tiny_log, monkeypatch):
    from skyharvest.learn import localize

    counts, pso = [], localize.pso
    monkeypatch.setattr(localize, "pso", lambda obj, *a, **k: counts.append(pso(obj, *a, **k)) or counts[-1])
    learn(tiny_log, tiny_sc, n_particles=3, iterations=5, patience=None, tol=0.0)
    for res in counts:  # one swarm per unknown node: n evaluations, then n per iteration
        assert res.evaluations == 3 * (1 + 5)


def test_joint_off_is_the_anchors_only_recipe(tiny_sc, tiny_log):
    fit = learn(tiny_log, tiny_sc, joint=False)
    assert fit.correction is None and fit.info["labelled"] == [] and "fits" not in fit.info


def test_joint_misfit_sigma_off_keeps_the_shadowing(tiny_sc, tiny_log):
    # +-6 dB on the two sides of the diagonal: a misfit of the labelled data beyond the shadowing
    log = _biased(tiny_log, tiny_sc, lambda xy, node: np.where(xy[:, 0] > xy[:, 1], 6.0, -6.0))
    on, off = learn(log, tiny_sc), learn(log, tiny_sc, misfit_sigma=False)
    assert on.info["fits"][0]["misfit_db"]["los"] > 1.0 and "misfit_db" not in off.info["fits"][0]
    # localized with the widened sigma, each node's misfit sum (residuals over sigma) is far smaller, and so is
    # the excess scatter its posterior is tempered by
    for a, b in zip(on.estimates, off.estimates):
        assert a.objective < b.objective / 2 and a.tempering < b.tempering


def _scripted_localizer(monkeypatch, rounds):
    """Localizer.run returns the scripted estimates: per round, node -> (position, uncertainty_m)."""
    from skyharvest.learn import joint
    from skyharvest.learn.localize import NodeEstimate

    def run(self, channel, correction=None, previous=None, model_tempering=None):
        done = self.__dict__.setdefault("scripted_rounds", 0)  # per learner run: each learn() starts the script
        self.scripted_rounds = done + 1
        script = rounds[min(done, len(rounds) - 1)]
        return [NodeEstimate(k, np.array(xy, dtype=float), 0.0, 1, uncertainty_m=u) for k, (xy, u) in script.items()]

    monkeypatch.setattr(joint.Localizer, "run", run)


def test_joint_rounds_confidence_and_tolerance(tiny_sc, tiny_log, monkeypatch):
    # round 1: node 1 confident (u = 1 m), node 2 not (20 m); round 2: both, each moved 2 m; then still
    script = [{1: ((140.0, 75.0), 1.0), 2: ((70.0, 130.0), 20.0)},
              {1: ((142.0, 75.0), 1.0), 2: ((70.0, 132.0), 1.0)}]
    _scripted_localizer(monkeypatch, script)
    assert learn(tiny_log, tiny_sc).info["rounds"] == 3  # defaults: [] -> [1] -> [1, 2], moves of 2 m > 0.5 m
    assert learn(tiny_log, tiny_sc, joint_rounds=2).info["rounds"] == 2
    assert learn(tiny_log, tiny_sc, joint_tol_m=2.5).info["rounds"] == 2  # 2 m moves are within tolerance
    fit = learn(tiny_log, tiny_sc, confident_m=0.5)  # nobody is ever confident: one anchors-only fit
    assert fit.info["rounds"] == 1 and fit.info["labelled"] == []
    fit = learn(tiny_log, tiny_sc, confident_m=25.0)  # both confident after round 1
    assert fit.info["labelled"] == [1, 2] and fit.info["rounds"] == 2


def test_channel_ordering_keeps_nlos_below_los(tiny_sc, tiny_log):
    # the tiny log has LoS data only: the NLoS curve is its prior line (here 40 dB above LoS) and the penalties
    from conftest import ground_links

    d, phi = ground_links(np.linspace(1.0, 200.0, 50), 60.0)

    def worst(ch):  # how far NLoS lies above LoS at most
        return float((ch.mean_gain_db(d, phi, np.zeros(50, bool)) - ch.mean_gain_db(d, phi, np.ones(50, bool))).max())

    high = {"nlos_gain_100m_db": -40.0, "nlos_gain_100m_sd": 1.0, "max_iter": 200}
    assert worst(channel_only(tiny_log, tiny_sc, **high, ordering=1e4)) < 1.0
    assert worst(channel_only(tiny_log, tiny_sc, **high, ordering=1e-6)) > 10.0  # a weight, not just a switch


def _spy(monkeypatch, owner, name):
    """Record every call's arguments and result of owner.name."""
    calls, f = [], getattr(owner, name)

    def spy(*a, **k):
        out = f(*a, **k)
        calls.append((a, k, out))
        return out

    monkeypatch.setattr(owner, name, spy)
    return calls


def test_localize_starts(tiny_sc, tiny_log, monkeypatch):
    from skyharvest.learn import localize

    def starts(**change):
        calls = _spy(monkeypatch, localize, "_pick_starts")
        learn(tiny_log, tiny_sc, **change)
        monkeypatch.undo()
        return [len(out) for _, _, out in calls]

    assert max(starts()) > 1  # the reference: several starts by default
    assert starts(n_starts=1) == [1, 1]  # one per unknown node
    assert starts(start_separation=1000.0) == [1, 1]  # every other start is within 1000 m of the best


def test_localize_seed_spread_of_the_swarm(tiny_sc, tiny_log, monkeypatch):
    from skyharvest.learn import localize

    calls = _spy(monkeypatch, localize, "pso")
    learn(tiny_log, tiny_sc, seed_spread=3.0, n_particles=200)
    for _, k, _ in calls:
        init = k["init"]
        spread = (init[1:] - init[0]).std(axis=0)  # particles around the start (projection aside)
        assert (spread > 2.0).all() and (spread < 4.0).all()


def test_localize_robust_zoom_levels(tiny_sc, tiny_log, monkeypatch):
    from skyharvest.learn.objective import NodeObjective

    def capped(**change):
        calls = _spy(monkeypatch, NodeObjective, "values")
        learn(tiny_log, tiny_sc, n_starts=1, **change)
        monkeypatch.undo()
        return sum(1 for _, k, _ in calls if k.get("cap") is not None)

    # per unknown node: the scan, then robust_zoom of the 3 zoom levels for its one start
    assert capped(robust_zoom=0) == 2 and capped(robust_zoom=3) == 2 * (1 + 3) and capped() == 2 * (1 + 1)


def _biased(log, scenario, bias):
    """``log`` with bias(uav_xy, node) dB added to every gain: a model error the segmented channel cannot fit."""
    from skyharvest.learn.log import MeasurementLog

    uav_xy, node, gain, flight = (a.copy() for a in log.arrays)
    out = MeasurementLog.for_scenario(scenario)
    out.add(uav_xy, node, gain + bias(uav_xy, node), flight)
    return out


def test_model_error_radius_zero_is_off(tiny_sc, tiny_log):
    # every gain of the unknown nodes 8 dB high: their residuals at the estimate share a sign, neighbours
    # within 50 m correlate, and the posterior is tempered by the overcount; radius 0 turns that off
    log = _biased(tiny_log, tiny_sc, lambda xy, node: np.where(node >= 1, 8.0, 0.0))
    on = [e.tempering for e in learn(log, tiny_sc).estimates]
    off = [e.tempering for e in learn(log, tiny_sc, model_error_radius_m=0.0).estimates]
    assert min(on) > 2.0 and max(off) < min(on) / 2


def _quadratic(x):
    x = np.atleast_2d(x)
    return ((x - np.array([0.3, 0.7])) ** 2).sum(axis=1)


def _swarm(**change):
    from skyharvest.learn.learner import learning_config_from_dict
    from skyharvest.learn.pso import pso

    cfg = learning_config_from_dict(change).localize.pso
    return pso(_quadratic, np.zeros(2), np.ones(2), np.random.default_rng(0), cfg)


@pytest.mark.parametrize("key", ["inertia", "cognitive", "social"])
def test_pso_coefficients_change_the_swarm(key):
    base = _swarm(patience=None, iterations=10)
    changed = _swarm(patience=None, iterations=10, **{key: 0.0})
    assert changed.history != base.history


def test_pso_max_velocity_bounds_each_move():
    # no attraction and no inertia clipped: one iteration moves each particle by at most max_velocity x width
    from skyharvest.learn.learner import learning_config_from_dict
    from skyharvest.learn.pso import pso

    cfg = learning_config_from_dict({"max_velocity": 0.001, "iterations": 1, "n_particles": 5}).localize.pso
    init = np.full((5, 2), 0.9)
    res = pso(_quadratic, np.zeros(2), np.ones(2), np.random.default_rng(0), cfg, init=init)
    assert np.abs(res.x - 0.9).max() <= 0.001 + 1e-12 and res.f < _quadratic(init[:1])[0]


def test_pso_patience_and_tol_stop_the_swarm():
    # every improvement is below tol = 10: the swarm stalls from its first iteration and stops after `patience`
    assert _swarm(patience=2, tol=10.0, iterations=30).iterations == 2
    assert _swarm(patience=2, tol=0.0, iterations=30).iterations > 2  # the reference: real improvements count


class _Curves:
    """A stand-in channel: LoS -80 dB, NLoS -110 dB at every distance, sigmas 1 and 2 dB."""

    sigma_los, sigma_nlos = 1.0, 2.0

    def mean_gain_db(self, d, phi, los):
        return np.where(los, -80.0, -110.0) + 0.0 * np.asarray(d, float)


def _cells(mean, los, node=None, point=None):
    from skyharvest.learn.channel_data import TrainingSet

    k = len(mean)
    return TrainingSet(np.full(k, 100.0), np.zeros(k), np.asarray(los, bool), np.asarray(mean, float), np.ones(k),
                       np.zeros(k), None, None if node is None else np.asarray(node),
                       None if point is None else np.asarray(point, float))


def test_link_class_settings_from_the_learning_table():
    from skyharvest.learn.learner import learning_config_from_dict
    from skyharvest.learn.link_class import los_posterior

    def config(**change):
        return learning_config_from_dict(change).joint.link_classes()

    # one cell 10.1 dB below LoS, mapped LoS: 0.81 nats for NLoS; the prior's log(0.8/0.2) = 1.39 keeps it LoS,
    # log(0.55/0.45) = 0.20 does not
    one = _cells([-90.1], [True])
    assert los_posterior(one, one.los, _Curves(), config(class_coupling=0.0))[0] > 0.5
    assert los_posterior(one, one.los, _Curves(), config(class_coupling=0.0, class_prior_error=0.45))[0] < 0.5
    # a run of 11 cells 5 m apart mapped NLoS, all on the LoS curve but the ambiguous middle one (10 dB below):
    # its neighbours make it LoS (default coupling 2.2 within 10 m); alone (coupling 0, or radius 1 m) it is not
    mean = np.full(11, -80.0)
    mean[5] = -90.0
    run = _cells(mean, np.zeros(11, bool), np.zeros(11, int), np.column_stack([np.arange(11) * 5.0, np.zeros(11)]))
    assert los_posterior(run, run.los, _Curves(), config())[5] > 0.5
    assert los_posterior(run, run.los, _Curves(), config(class_coupling=0.0))[5] < 0.5
    assert los_posterior(run, run.los, _Curves(), config(class_radius_m=1.0))[5] < 0.5


def test_the_expected_world_draws_come_from_the_runs_fourth_stream(tiny_sc, learned):
    """WorldModel.expected_world draws its posterior samples from ``default_rng([seed, 4, updates])``: a stream
    of its own (1: simulated training, 2: random flights, 3: exploration), fixed by the update count so that a
    resume repeats it, and the same from version to version (a published run's numbers are made of it)."""
    # catches: world_model.py `default_rng([self.ctx.seed, 4, self.learner.updates])` -> `[..., 5, ...]`
    from skyharvest.agents.world_model import WorldModel

    learner, most_likely = learned
    wm = WorldModel(context(tiny_sc, settings(model={"plan_samples": 3}, learning=FAST_LEARNING), seed=5))
    wm.learner = learner
    got = wm.expected_world(most_likely).step_data

    def from_stream(entropy):
        return learner.expected_world(np.random.default_rng(entropy), 3, most_likely).step_data

    np.testing.assert_array_equal(got, from_stream([5, 4, learner.updates]))
    assert not any(np.array_equal(got, from_stream(s)) for s in ([5, 1], [5, 2], [5, 3]))
