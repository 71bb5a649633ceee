# An allocation proposed by the stake-selected proposer EV in one PoS consensus round (eqs. 18-23).

int32 timeslot                 # index k of the slot the allocation is for
int64 stamp_ns                 # sender's time of publication, nanoseconds
string sender                  # name of the publishing node
uint16 eva_id                  # index of the EVA whose EVs take part
uint32 consensus_round         # round number within the slot, from 0
uint32 proposer_ev_id          # EV chosen as proposer (by stake, battery age and seeded randomness)
float64 setpoint_kw            # EVA setpoint the allocation must deliver, kW
uint32[] ev_ids                # EVs in the allocation
float64[] power_kw             # proposed grid-side power per EV in ev_ids order, kW (+ = charging)
uint64 digest                  # hash of (eva_id, timeslot, round, ev_ids, power_kw) that votes refer to
uint8[] signature              # Ed25519 signature of the sender (docs/security.md): every other field, the type and the day
