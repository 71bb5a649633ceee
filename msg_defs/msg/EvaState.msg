# Aggregate state of one EVA after its slot's allocation, published by its pos_allocator.

int32 timeslot                 # index k of the slot this state reports on
int64 stamp_ns                 # sender's time of publication, nanoseconds
string sender                  # name of the publishing node
uint16 eva_id                  # index of the EVA
uint32 day                     # index of the simulated day (episode)
float64 energy_kwh             # aggregate stored energy E^k of the plugged-in EVs, kWh
float64 power_kw               # aggregate grid-side power actually delivered in the slot, kW
float64 power_min_kw           # P_EVA_min^k: sum of plugged-in EVs' discharge SOP limits, negative, kW (eq. 7)
float64 power_max_kw           # P_EVA_max^k: sum of plugged-in EVs' charge SOP limits, kW (eq. 7)
float64 feasible_low_kw        # lowest power feasible after the eqs. 5-6 and envelope projection, kW
float64 feasible_high_kw       # highest power feasible after the eqs. 5-6 and envelope projection, kW
float64 setpoint_kw            # setpoint the EVA agent asked for, kW
float64 tracking_error_kw      # power_kw - setpoint_kw, kW
bool violation                 # true when the unprojected setpoint violated eqs. 5-7 (the CMDP cost c^i = 1)
uint32 n_plugged               # number of EVs plugged in during the slot
uint32 n_unavailable           # number of plugged-in EVs that did not report or took no part
uint32 consensus_rounds        # PoS consensus rounds needed to commit the allocation
bool fallback                  # true when consensus failed and the safe fallback allocation was used
uint8[] signature              # Ed25519 signature of the sender (docs/security.md): every other field, the type and the day
