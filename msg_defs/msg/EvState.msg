# State of one EV's battery as reported by its ev_battery node (or a charger gateway) at the
# START of a timeslot. Grid-side power is positive when charging. Energies are battery-side.

int32 timeslot                 # index k of the slot this state opens (0..K-1; K when the day ends)
int64 stamp_ns                 # sender's time of publication, nanoseconds since the epoch (or sim time)
string sender                  # name of the publishing node
uint32 ev_id                   # EV index n, fixed for the EV population of a config
uint16 eva_id                  # index of the EV aggregator (EVA) the EV belongs to
float64 soc                    # state of charge, fraction 0..1
float64 energy_kwh             # stored energy e_n^k in kWh at the start of the slot
float64 capacity_kwh           # usable battery capacity Q_n in kWh
float64 e_min_kwh              # lower energy envelope e_min_n^{k+1} at the next slot boundary, kWh
float64 e_max_kwh              # upper energy envelope e_max_n^{k+1} at the next slot boundary, kWh
float64 p_charge_max_kw        # state-of-power charge limit for this slot, grid side, kW (>= 0)
float64 p_discharge_max_kw     # state-of-power discharge limit for this slot, grid side, kW (>= 0)
float64 applied_power_kw       # grid-side power applied during the previous slot, kW (+ = charging)
float64 soh_pct                # state of health, percent (100 = new)
float64 equivalent_full_cycles # equivalent full cycles w accumulated so far
bool plugged_in                # true while the EV is connected (arrival_slot <= k < departure_slot)
bool available                 # false when the EV does not take part this slot (fault, opt-out)
int32 departure_slot           # first slot the EV is no longer plugged in (its target energy is due then)
float64 stake_kwh              # energy the EV has locked as PoS stake, kWh
uint8 defaults_used            # what the sender took from the day's configuration for want of a measured or
                               # announced value (a charger gateway's EVs; 0 from the battery model): bits below
uint8 DEFAULT_DEPARTURE = 1    # departure_slot is the day's (the charger gave no departure time)
uint8 DEFAULT_SOC = 2          # energy_kwh is the battery model's step (the charger's reading had no SoC)
uint8 DEFAULT_TARGET = 4       # the envelope's departure target is the day's (no energy amount given)
uint8 DEFAULT_POWER_LIMITS = 8 # the charger's limits are the day's (no V2X max charge / discharge power)
uint8[] signature              # Ed25519 signature of the sender (docs/security.md): every other field, the type and the day
