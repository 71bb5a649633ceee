# All EV setpoints of one EVA for one timeslot in one message (the batched EV fleet's command), as
# parallel arrays: entry n of ev_id and power_kw is one EV's EvSetpoint. Primitive arrays, not
# EvSetpoint[]: rclpy converts a sequence of nested messages element by element.

int32 timeslot                 # index k of the slot the setpoints apply to
int64 stamp_ns                 # sender's time of publication, nanoseconds
string sender                  # name of the publishing node
uint16 eva_id                  # index of the EVA that allocated them
uint32 consensus_round         # PoS consensus round that committed the allocation
bool fallback                  # true when the safe fallback allocation is used
uint32[] ev_id                 # EV index n of each entry
float64[] power_kw             # grid-side power to apply during the slot, kW (+ = charging), per entry
uint8[] signature              # Ed25519 signature of the sender (docs/security.md): every other field, the type and the day
