# Outcome of one PoS consensus round: committed when approving stake exceeds 2/3 of the total.

int32 timeslot                 # index k of the slot
int64 stamp_ns                 # sender's time of publication, nanoseconds
string sender                  # name of the publishing node
uint16 eva_id                  # index of the EVA
uint32 consensus_round         # round number that ended
bool committed                 # true when the quorum approved the proposal
bool fallback                  # true when the round limit was hit and the fallback allocation applies
uint64 proposal_digest         # digest of the committed (or rejected) proposal
float64 approve_stake_kwh      # stake of the approving EVs, kWh
float64 total_stake_kwh        # stake of every voting-eligible EV, kWh
uint32[] ev_ids                # EVs of the final allocation
float64[] power_kw             # final grid-side power per EV in ev_ids order, kW
uint8[] signature              # Ed25519 signature of the sender (docs/security.md): every other field, the type and the day
