# State of the distribution grid, published by dso_grid when it opens (or closes) a timeslot.

uint8 PHASE_OPEN = 0           # slot k is open: EVAs may now choose their setpoints
uint8 PHASE_CLOSED = 1         # slot k is closed: every EVA reported, the load below includes slot k
uint8 PHASE_TIMEOUT = 2        # slot k was closed after a timeout with missing reports
uint8 PHASE_DAY_END = 3        # the day (episode) is over

int32 timeslot                 # index k of the slot
int64 stamp_ns                 # sender's time of publication, nanoseconds
string sender                  # name of the publishing node
uint32 day                     # index of the simulated day (episode)
uint8 phase                    # one of the PHASE_* constants
float64[24] grid_load_history_kw # last 24 total grid loads P^{k-23..k}, kW, oldest first (MACPO state)
float64 base_load_kw           # non-EV base load P_base^k in the slot, kW
float64 pv_kw                  # photovoltaic generation P_pv^k in the slot, kW
float64 wind_kw                # wind generation P_wt^k in the slot, kW
float64 tariff_per_kwh         # time-of-use tariff c^k in the slot, currency per kWh
float64 load_variance_kw2      # variance of the grid load so far in the day, kW^2
float64 transformer_headroom_kw # S cos(phi) minus the load without EVs in the slot, kW (eq. 6)
float64[] eva_power_budget_kw  # per-EVA power budget for the slot, kW, indexed by eva_id (empty: none)
# The budget message's record of what the DSO projected, per EVA indexed by eva_id (all four arrays
# empty when not a budget message): the EVA's single source for its EvaState, whatever order the
# agent's setpoint and the budget reach its allocator in. (The sender array sits between the two
# float64 arrays: rclpy's serialize_message counts 4 bytes of alignment for an empty float64[] after a length, this order
# keeps its excess within the 7 end bytes the bag reader tolerates, v2g_ros/bag/reader.py.)
string[] eva_setpoint_sender   # who sent it: the EVA's agent, its allocator (a hold), or "" (none came)
float64[] eva_setpoint_kw      # the setpoint the DSO projected, kW (none came: the stand-in it used, the EVA's zero-power point)
bool[] eva_violation           # the projection changed it (core safety.project_eva_power raw_violation, as the DSO counts it)
uint8[] signature              # Ed25519 signature of the sender (docs/security.md): every other field, the type and the day
