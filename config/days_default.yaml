# Distribution of days for training and evaluation (v2g_ros/core/day_distribution.py, docs/days.md).
# A day = the scenario config's time axis, grid, costs, efficiencies and EVA count, plus drawn base
# load, PV, wind, tariff and EV sessions. One call of sample_days draws one EV population (size,
# EVA split, capacities, chargers, V2G ability) shared by all its days; each day draws its own
# profiles and sessions.
#
# A range {low, high} is drawn uniformly (log_uniform: true draws log(x) uniformly). A range's
# `heldout: [a, b]` band and the `heldout_*` lists below name the parts only split "heldout" draws
# from; split "train" never draws them. A heldout day draws every dimension that has a held-out part
# from that part only, and every other dimension from its full range, from a seed stream of its own.
#
# The paper's day (paper_day: scenario_default.yaml with its seed) is one point of the training
# part: each "paper:" comment says where it sits.

# Calendar year of the drawn dates: weekdays and holidays for BDEW, the day of the year for the
# weather. 2010 is the year of the TRY 2010 weather file and of the scenario's holiday list.
year: 2010
# Held-out months: every 4th month from March (spring, summer, autumn each lose one month, so the
# training split still sees every season). paper: 20 April is a training month.
heldout_months: [3, 7, 11]

base_load:
  # Every BDEW standard load profile demandlib ships (v2g_ros.core.profiles.BDEW_PROFILE_TYPES).
  profile_types: [h0, h0_dyn, g0, g1, g2, g3, g4, g5, g6, l0, l1, l2]
  # The household types; a mixed day combines one of them with one non-household type.
  household_types: [h0, h0_dyn]
  # Held out: shops (g4) and dairy/livestock farms (l1), one commercial and one agricultural shape
  # that resemble training types (g0, l0) without being any of them.
  heldout_types: [g4, l1]
  # Probability that a day's base load is a single type (drawn from all allowed types); otherwise it
  # is household_share of a household type plus the rest of a non-household type (shares of
  # annual energy, demandlib's normalisation). paper: a single type, h0_dyn.
  single_type_share: 0.4
  household_share: {low: 0.2, high: 0.9}
  # The day's peak of the base load (slot means over the K day slots) as a fraction of the
  # transformer limit (3200 kW): light feeders at 40 %, near-saturated ones at 95 % where any
  # uncontrolled charging overloads. paper: 2257 kW = 0.705.
  peak_fraction: {low: 0.40, high: 0.95}

renewables:
  # Installed PV (kWp, the scenario's plane and PVWatts settings): none up to 3 MWp, whose ~2.5 MW
  # summer midday output exceeds most base loads. paper: 1000 kWp.
  pv_kwp: {low: 0.0, high: 3000.0}
  # Number of turbines of the scenario's type (E-53/800, 0.8 MW each), fractional = a smaller
  # machine: none up to 2.4 MW. paper: 1.
  wind_turbines: {low: 0.0, high: 3.0}
  # The day's net exogenous load (base - PV - wind) must stay at least this fraction of the
  # transformer limit above grid.tie_line_min_kw in every day slot, so the tie-line's lower bound
  # holds with every EV idle (with tie_line_min_kw = 0 the feeder never exports). PV and wind of a
  # day that would break it are scaled down together; profiles.source records the factor.
  min_net_load_fraction: 0.02

tariff:
  # Probability that a day's tariff is a day-ahead-like hourly curve; otherwise a TOU family.
  day_ahead_share: 0.5
  # Every price of a day is multiplied by this factor: the price level relative to the cost
  # parameters (battery 300 per kWh, alpha) from a fifth to five times the paper's, a span wider
  # than retail tariffs between countries once read in one currency. paper: 1.
  currency_scale: {low: 0.2, high: 5.0, log_uniform: true}
  # TOU families as [start_hour, end_hour, price] periods at currency_scale 1 (the paper's unit).
  tou_families:
    # The paper's tariff: Beijing general industrial & commercial TOU (scenario_default.yaml profiles).
    beijing: [[23.0, 7.0, 0.2833], [7.0, 10.0, 0.6725], [10.0, 15.0, 1.0853], [15.0, 18.0, 0.6725],
              [18.0, 21.0, 1.0853], [21.0, 23.0, 0.6725]]
    # Two-period day/night tariff (a night window of 7 h, as Economy-7-style meters): cheap
    # midnight to 07:00, one day price otherwise; stylised prices of the Beijing tariff's span.
    day_night: [[0.0, 7.0, 0.35], [7.0, 24.0, 0.85]]
    # Three-period tariff with morning and evening peaks (the windows of Ontario's winter TOU:
    # off-peak 19-7 h, mid-peak 11-17 h, on-peak 7-11 and 17-19 h); stylised 1 : 1.4 : 2.1 prices.
    morning_evening_peaks: [[19.0, 7.0, 0.45], [7.0, 11.0, 0.95], [11.0, 17.0, 0.63], [17.0, 19.0, 0.95]]
    # Three-period tariff with one evening peak (the windows of US residential TOU with a 16-21 h
    # peak and a super-off-peak night): stylised prices.
    evening_peak: [[0.0, 6.0, 0.35], [6.0, 16.0, 0.55], [16.0, 21.0, 1.2], [21.0, 24.0, 0.55]]
  # Held-out TOU family: the only one with a morning peak.
  heldout_tou_families: [morning_evening_peaks]
  # Day-ahead-like curve (no price data ships offline): a merit-order-like map of the day's hourly
  # residual load x = (base - PV - wind) / transformer limit,
  #   price_h = level * (1 + spread * tanh((x_h - midpoint) / width)) + level * noise * N(0, 1),
  # level = reference_level * currency_scale. tanh is a smooth merit order: flat near the midpoint,
  # a must-run floor at low residual load and a peaker cap at high; spread > 1 gives negative prices
  # when renewables push the residual load low, the evening peak gets the highest prices.
  day_ahead:
    # The Beijing tariff's time-weighted daily mean (8 h each at 0.2833, 0.6725, 1.0853), so a
    # curve at currency_scale 1 costs about what the paper's tariff does.
    reference_level_per_kwh: 0.6804
    # Relative half-range of the curve. Held out: the band 0.9-1.1 (prices just reaching zero).
    spread: {low: 0.2, high: 1.6, heldout: [0.9, 1.1]}
    midpoint: {low: 0.2, high: 0.7}   # residual-load fraction at which the price is the level
    width: {low: 0.1, high: 0.5}      # residual-load fraction over which the price swings
    noise: {low: 0.0, high: 0.15}     # std of independent hourly noise, as a fraction of the level

fleet:
  # EV count as a multiple of the scenario's fleet.n_ev (509). paper: 1.
  size_factor: {low: 0.5, high: 1.5}
  # EVA shares ~ Dirichlet(concentration, ..., concentration) over the EVAs: with 8 and 4 EVAs a
  # share is 0.25 +- 0.075 (one std), so EVAs range from about half to twice the equal share.
  # paper: equal split.
  eva_share_concentration: 8.0
  # Per day: arrival clock hour, next-morning departure hour and arrival SOC are clipped normals
  # with the scenario's clip bounds ([15, 21] h, [6, 10] h, [0.2, 0.8]) and these means and stds.
  # paper: N(18, 1), N(8, 1), N(0.5, 0.1).
  arrival_hour_mean: {low: 16.5, high: 19.5}
  arrival_hour_std: {low: 0.5, high: 2.0}
  departure_hour_mean: {low: 6.5, high: 9.5}
  departure_hour_std: {low: 0.5, high: 1.5}
  soc_arrival_mean: {low: 0.3, high: 0.7}
  soc_arrival_std: {low: 0.05, high: 0.2}
  # Per day: departure targets ~ U[target_low, target_low + target_width] (capped at fleet.soc_max),
  # inside the scenario's [soc_min, soc_max]. paper: 0.8 with width 0.
  target_low: {low: 0.7, high: 0.9}
  target_width: {low: 0.0, high: 0.1}
  # Share of the population's EVs without V2G (discharge limit 0); the others discharge at their
  # charger's charge limit (a symmetric bidirectional charger, as the paper's 6 kW both ways).
  # paper: 0.
  no_v2g_share: {low: 0.0, high: 0.5}
  # Fleet mixes: vehicle classes with a weight (share of EVs), a capacity range (kWh, uniform) and
  # charger ratings [kW, probability] (3.7 and 7.4 kW single-phase 16/32 A, 11 and 22 kW
  # three-phase 16/32 A). Larger batteries come with faster chargers, so a full-power charge from
  # the lowest arrival SOC to the highest target fits the shortest plug-in of about 9 h for every
  # class but the slowest small-car chargers (docs/days.md gives the measured share of
  # unreachable targets). paper: "paper".
  mixes:
    paper:
      - {weight: 1.0, capacity_kwh: [24.0, 24.0], chargers_kw: [[6.0, 1.0]]}
    compact:
      - {weight: 0.6, capacity_kwh: [24.0, 40.0], chargers_kw: [[3.7, 0.4], [7.4, 0.4], [11.0, 0.2]]}
      - {weight: 0.3, capacity_kwh: [40.0, 65.0], chargers_kw: [[7.4, 0.5], [11.0, 0.5]]}
      - {weight: 0.1, capacity_kwh: [65.0, 100.0], chargers_kw: [[11.0, 0.7], [22.0, 0.3]]}
    mixed:
      - {weight: 0.35, capacity_kwh: [24.0, 40.0], chargers_kw: [[3.7, 0.3], [7.4, 0.4], [11.0, 0.3]]}
      - {weight: 0.35, capacity_kwh: [40.0, 65.0], chargers_kw: [[7.4, 0.4], [11.0, 0.5], [22.0, 0.1]]}
      - {weight: 0.3, capacity_kwh: [65.0, 100.0], chargers_kw: [[11.0, 0.7], [22.0, 0.3]]}
    long_range:
      - {weight: 0.1, capacity_kwh: [24.0, 40.0], chargers_kw: [[7.4, 0.5], [11.0, 0.5]]}
      - {weight: 0.4, capacity_kwh: [40.0, 65.0], chargers_kw: [[7.4, 0.3], [11.0, 0.6], [22.0, 0.1]]}
      - {weight: 0.5, capacity_kwh: [65.0, 100.0], chargers_kw: [[11.0, 0.6], [22.0, 0.4]]}
  # Held-out mix: the even blend of the three classes, between the training mixes.
  heldout_mixes: [mixed]
  # A drawn day is kept only if its EVs' departure needs fit under the transformer limit less this
  # share of it (day_distribution.day_fits_feeder: a max-flow check with each EV at its charger /
  # SOP limit, no V2G); otherwise the day's profiles and sessions are drawn again. Without it a
  # large long-range fleet on a near-saturated feeder can need more energy than the night's
  # headroom, a day no schedule (OPT included) can serve. 5 % keeps OPT feasible on every day
  # checked (docs/days.md); about 1 day in 400 is redrawn.
  headroom_margin: 0.05
  # Days drawn in vain before sample_days refuses the population (a ConfigError naming the ranges
  # to lower); with the default ranges a redraw is rare and a second one was never needed.
  max_redraws: 20
