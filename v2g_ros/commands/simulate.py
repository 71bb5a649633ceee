"""Run one day of the V2G scenario under a strategy and print its indices.

Strategies:
  uncontrolled  BL1: every EV charges at full power from arrival until full (no grid limit; shows
                the paper's Fig. 4 overload of the 3200 kW transformer limit)
  zero          the environment with every EVA asking for 0 kW (the safety layer still charges
                what the EVs need to reach their targets)
  random        the environment with uniform random actions in [-1, 1] (seeded by --seed)
  BL2 BL3 BL4 OPT  the optimisation baselines of v2g_ros.core.baselines
  policy        a trained checkpoint (--policy PATH), run online through the environment
Every strategy's per-EV schedule is measured by v2g_ros.core.evaluation.evaluate_day, the same
physics and indices `v2g evaluate` uses; online strategies also report their CMDP cost count.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

ENV_STRATEGIES = ("zero", "random", "policy")
BASELINE_STRATEGIES = {"uncontrolled": "BL1", "BL2": "BL2", "BL3": "BL3", "BL4": "BL4", "OPT": "OPT"}
STRATEGIES = ("uncontrolled", "zero", "random", "BL2", "BL3", "BL4", "OPT", "policy")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default=None, help="scenario YAML (default: config/scenario_default.yaml)")
    parser.add_argument("--seed", type=int, default=None, help="day seed (default: the config's seed)")
    parser.add_argument("--strategy", choices=STRATEGIES, default="uncontrolled", help="strategy (default uncontrolled)")
    parser.add_argument("--policy", default=None, help="checkpoint for --strategy policy")


def _online_schedule(scenario, config, strategy: str, seed: int, policy_path):
    from v2g_ros.core.env import run_policy_day

    if strategy == "zero":
        policy = None
    elif strategy == "random":
        rng = np.random.default_rng(seed)

        def policy(obs):
            return rng.uniform(-1.0, 1.0, obs.shape[0])
    else:
        if policy_path is None:
            raise SystemExit("v2g simulate: --strategy policy needs --policy PATH (a checkpoint from `v2g train`)")
        from v2g_ros.rl.checkpoint import load_policy

        policy = load_policy(policy_path)
    if policy is None:
        result = _run_zero_power(scenario, config)
    else:
        result = run_policy_day(scenario, policy, config)
    return result


def _run_zero_power(scenario, config):
    """Zero-power proposals go through the env's step_power_kw (a = 0 is the middle of eq. 7's range, not 0 kW)."""
    from v2g_ros.core.env import V2GVecEnv, day_result

    env = V2GVecEnv(config, scenarios=[scenario])
    env.reset()
    info = {}
    for _ in range(env.n_slots):
        *_, info = env.step_power_kw(np.zeros((1, env.n_agents)))
    return day_result(env, info)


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
    from v2g_ros.core import evaluation
    from v2g_ros.core.envelopes import unreachable_targets

    for report in unreachable_targets(scenario.fleet, scenario.time, scenario.eta_charge):
        print(f"warning: EV {report.ev_id} cannot reach its target {report.target_kwh:.2f} kWh "
              f"(at most {report.reachable_kwh:.2f} kWh by departure); it charges flat out", file=sys.stderr)
    online_costs = None
    if args.strategy in ENV_STRATEGIES:
        result = _online_schedule(scenario, config, args.strategy, seed, args.policy)
        day = evaluation.StrategyDay(result.ev_power_kw, [], result.indices["tracking_error_kw"])
        online_costs = result.indices["violation_steps"]
    else:
        day = evaluation.baseline_strategy(BASELINE_STRATEGIES[args.strategy], config.battery_params)(scenario)
    state, soh_before = evaluation.initial_aging(scenario.fleet.n_ev, config.battery_params)
    indices, _ = evaluation.evaluate_day(scenario, args.strategy, day, state, soh_before, config.battery_params)
    print_indices(indices, scenario, config, online_costs)
    return 0


def print_indices(indices, scenario, config, online_costs) -> None:
    from v2g_ros.core import objective

    limit = config.grid.transformer_limit_kw
    f1 = indices.load_fluctuation_cost + config.costs.psi_per_kw * indices.mean_net_load_kw
    rows = [
        ("strategy", indices.strategy),
        ("day seed", indices.seed),
        ("EVs / EVAs", f"{scenario.fleet.n_ev} / {scenario.n_eva}"),
        ("load variance sigma^2 (kW^2)", f"{indices.load_variance_kw2:,.1f}"),
        ("F1 = alpha sigma^2 + psi f1", f"{f1:,.2f}"),
        ("F2 charging cost (TOU)", f"{indices.charging_cost:,.2f}"),
        ("F3 degradation cost (SOH lost today)", f"{indices.degradation_cost:,.2f}"),
        ("F1 + F2 + F3", f"{f1 + indices.charging_cost + indices.degradation_cost:,.2f}"),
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
