# The day's objective terms and grid indices, published by dso_grid at the end of a day.

int32 timeslot                 # slot count K of the finished day
int64 stamp_ns                 # sender's time of publication, nanoseconds
string sender                  # name of the publishing node
uint32 day                     # index of the simulated day (episode)
float64 load_variance_kw2      # sigma^2: variance of the grid load P^k over the day, kW^2 (eq. 12)
float64 mean_net_load_kw       # f1: mean of P_load^k = -P_pv - P_wt + P_EVA over the day, kW (eqs. 9-10)
float64 f1_grid_cost           # F1 = alpha sigma^2 + psi f1, currency (eq. 8)
float64 f2_charging_cost       # F2 = sum_k c^k P_EVA^k dt, currency (eq. 3)
float64 f3_degradation_cost    # F3: battery degradation of the day priced, currency (eq. 4)
float64 total_cost             # F1 + F2 + F3, currency
float64 peak_load_kw           # highest grid load P^k of the day, kW
float64 overload_kwh           # energy above the transformer limit S cos(phi) over the day, kWh
float64 renewable_absorbed_kwh # PV and wind energy consumed locally over the day, kWh
uint32 violations              # number of (EVA, slot) pairs whose setpoint violated eqs. 5-7
float64[] eva_charging_cost    # per-EVA share of F2, currency, indexed by eva_id
float64[] eva_degradation_cost # per-EVA share of F3, currency, indexed by eva_id
float64[] eva_energy_kwh       # per-EVA energy drawn from the grid over the day, kWh (net of discharge)
uint32[] eva_violations        # per-EVA count of violating slots
uint8[] signature              # Ed25519 signature of the sender (docs/security.md): every other field, the type and the day
