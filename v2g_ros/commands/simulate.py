"""Run one day of the V2G scenario under a strategy and print its indices.

Strategies (the registry of v2g_ros.core.evaluation, shared with `v2g evaluate`):
  zero          the environment with every EVA asking for 0 kW (the safety layer still charges
                what the EVs need to reach their targets)
  BL1           uncontrolled: every EV charges at full power from arrival until full (no grid limit;
                shows the paper's Fig. 4 overload of the 3200 kW transformer limit); alias uncontrolled
  BL2 BL3 BL4 OPT  the optimisation baselines of v2g_ros.core.baselines
  MPC           online re-planning every slot (v2g_ros.core.baselines.mpc)
  FLAT          the flat-load rule online through the environment (v2g_ros.core.evaluation.FlatLoadRule)
  FLAT_DEADLINE that rule leaning with the tariff and meeting each EV's departure (DeadlineFlatRule)
and for this command only:
  random        the environment with uniform random actions in [-1, 1] (seeded by --seed)
  policy        a trained checkpoint (--policy PATH), run online through the environment
Every strategy's per-EV schedule is measured by v2g_ros.core.evaluation.evaluate_day, the same
physics and indices `v2g evaluate` uses; online strategies also report their CMDP cost count.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from v2g_ros.core.strategies import STRATEGY_ALIASES, STRATEGY_NAMES

SIMULATE_ONLY = ("random", "policy")
STRATEGIES = STRATEGY_NAMES + tuple(STRATEGY_ALIASES) + SIMULATE_ONLY


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default=None, help="scenario YAML (default: config/scenario_default.yaml)")
    parser.add_argument("--seed", type=int, default=None, help="day seed (default: the config's seed)")
    parser.add_argument("--strategy", choices=STRATEGIES, default="BL1", help="strategy (default BL1, uncontrolled)")
    parser.add_argument("--policy", default=None, help="checkpoint for --strategy policy")


def _policy_day(scenario, config, strategy: str, seed: int, policy_path):
    """random or a checkpoint policy, online through the environment."""
    from v2g_ros.core.evaluation import policy_strategy

    if strategy == "random":
        rng = np.random.default_rng(seed)

        def policy(obs):
            return rng.uniform(-1.0, 1.0, obs.shape[0])
    else:
        if policy_path is None:
            raise SystemExit("v2g simulate: --strategy policy needs --policy PATH (a checkpoint from `v2g train`)")
        from v2g_ros.rl.checkpoint import load_policy

        policy = load_policy(policy_path)
    return policy_strategy(policy, config)(scenario)


def run(args: argparse.Namespace) -> int:
    from v2g_ros.core.config import ConfigError, load_config
    from v2g_ros.core.scenario import sample_scenario

    try:
        config = load_config(args.config)
        seed = config.seed if args.seed is None else args.seed
        scenario = sample_scenario(config, seed)
    except ConfigError as error:
        print(f"v2g simulate: {error}", file=sys.stderr)
        return 2
    from v2g_ros.core import evaluation, strategies
    from v2g_ros.core.baselines import StrategyError
    from v2g_ros.core.envelopes import unreachable_targets

    for report in unreachable_targets(scenario.fleet, scenario.time, scenario.eta_charge):
        print(f"warning: EV {report.ev_id} cannot reach its target {report.target_kwh:.2f} kWh "
              f"(at most {report.reachable_kwh:.2f} kWh by departure); it charges flat out", file=sys.stderr)
    name = strategies.canonical_strategy_name(args.strategy)
    try:
        if name in SIMULATE_ONLY:
            day = _policy_day(scenario, config, name, seed, args.policy)
        else:
            day = strategies.strategy_by_name(name, config, config.battery_params)(scenario)
    except StrategyError as error:
        print(f"v2g simulate: {error}", file=sys.stderr)
        return 1
    state, soh_before = evaluation.initial_aging(scenario.fleet.n_ev, config.battery_params)
    indices, _ = evaluation.evaluate_day(scenario, name, day, state, soh_before, config.battery_params)
    online_costs = None if np.isnan(day.cmdp_cost_count) else day.cmdp_cost_count
    print_indices(indices, scenario, config, online_costs)
    return 0


def print_indices(indices, scenario, config, online_costs) -> None:
    from v2g_ros.core import objective

    limit = config.grid.transformer_limit_kw
    f1 = indices.load_fluctuation_cost + indices.mean_net_load_cost
    rows = [
        ("strategy", indices.strategy),
        ("day seed", indices.seed),
        ("EVs / EVAs", f"{scenario.fleet.n_ev} / {scenario.n_eva}"),
        ("load variance sigma^2 (kW^2)", f"{indices.load_variance_kw2:,.1f}"),
        ("F1 = alpha sigma^2 + psi f1", f"{f1:,.2f}"),
        ("F2 charging cost (TOU)", f"{indices.charging_cost:,.2f}"),
        ("F3 degradation cost (SOH lost today)", f"{indices.degradation_cost:,.2f}"),
        ("F1 + F2 + F3", f"{indices.objective_total:,.2f}"),
        ("DSO cost (charging + degradation + load fluctuation)", f"{indices.dso_cost:,.2f}"),
        ("EV energy delivered (battery side, kWh)", f"{indices.ev_energy_delivered_kwh:,.1f}"),
        ("peak grid load (kW)", f"{indices.peak_load_kw:,.1f}  (limit {limit:,.0f})"),
        ("transformer overload (kWh)", f"{indices.overload_kwh:,.1f}"),
        ("departure SOC min / mean", f"{indices.departure_soc.min():.3f} / {indices.departure_soc.mean():.3f}"),
        ("constraint violations", f"{indices.total_violations}  {dict((k, v) for k, v in indices.violations.items() if v)}"),
    ]
    if online_costs is not None:
        rows.append(("CMDP cost (agent-steps projected)", f"{online_costs:.0f}"))
    width = max(len(name) for name, _ in rows)
    for name, value in rows:
        print(f"{name:<{width}}  {value}")
    load = objective.grid_load_kw(scenario.profiles, indices.power_kw.sum(axis=0))
    slots = zip(scenario.time.slot_labels(), load)
    print("grid load by slot (kW): " + " ".join(f"{label}={value:.0f}" for label, value in slots))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="v2g simulate", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
