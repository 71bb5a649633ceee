# One validator EV's vote on a PoS proposal.

uint8 REASON_OK = 0            # the proposal passed every check
uint8 REASON_SOP_LIMIT = 1     # the EV's power is outside its SOP limits
uint8 REASON_ENVELOPE = 2      # the EV's next energy would leave its envelope
uint8 REASON_RULE = 3          # the allocation breaks the equal-headroom-fraction rule
uint8 REASON_SETPOINT = 4      # the allocation does not sum to the deliverable setpoint
uint8 REASON_DIGEST = 5        # the digest does not match the proposal's contents
uint8 REASON_PROPOSER = 6      # the sender is not the round's eligible proposer
uint8 REASON_SLOT = 7          # wrong EVA, timeslot, EV set or array shape
uint8 REASON_DISSENT = 8       # a vote against the validator's own verdict (core VoteReason.DISSENT)

int32 timeslot                 # index k of the slot
int64 stamp_ns                 # sender's time of publication, nanoseconds
string sender                  # name of the publishing node
uint16 eva_id                  # index of the EVA
uint32 consensus_round         # round number the vote belongs to
uint32 voter_ev_id             # EV casting the vote
uint64 proposal_digest         # digest of the proposal voted on
bool approve                   # true to approve
uint8 reason                   # one of the REASON_* constants
uint8[] signature              # Ed25519 signature of the sender (docs/security.md): every other field, the type and the day
