# All EV states of one EVA for one timeslot in one message (the EVA ledger, the PoS context, the
# batched EV fleet's report), as parallel arrays: entry n of every array is one EV, with the fields
# and units of EvState. Primitive arrays, not EvState[]: rclpy converts a sequence of nested
# messages element by element (~0.1 s for 2,500 EVs at each receiver), primitive arrays at once.

int32 timeslot                 # index k of the slot these states open (every entry's slot)
int64 stamp_ns                 # sender's time of publication, nanoseconds
string sender                  # name of the publishing node
uint16 eva_id                  # index of the EVA all states belong to
uint32[] ev_id                 # EV index n, one entry per EV of the EVA
float64[] soc                  # state of charge, fraction 0..1
float64[] energy_kwh           # stored energy e_n^k in kWh at the start of the slot
float64[] capacity_kwh         # usable battery capacity Q_n in kWh
float64[] e_min_kwh            # lower energy envelope e_min_n^{k+1} at the next slot boundary, kWh
float64[] e_max_kwh            # upper energy envelope e_max_n^{k+1} at the next slot boundary, kWh
float64[] p_charge_max_kw      # state-of-power charge limit for this slot, grid side, kW (>= 0)
float64[] p_discharge_max_kw   # state-of-power discharge limit for this slot, grid side, kW (>= 0)
float64[] applied_power_kw     # grid-side power applied during the previous slot, kW (+ = charging)
float64[] soh_pct              # state of health, percent (100 = new)
float64[] equivalent_full_cycles # equivalent full cycles w accumulated so far
bool[] plugged_in              # true while the EV is connected (arrival_slot <= k < departure_slot)
bool[] available               # false when the EV does not take part this slot (fault, opt-out)
int32[] departure_slot         # first slot the EV is no longer plugged in
float64[] stake_kwh            # energy the EV has locked as PoS stake, kWh
uint8[] signature              # Ed25519 signature of the sender (docs/security.md): every other field, the type and the day
