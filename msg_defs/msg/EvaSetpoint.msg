# Aggregate power chosen by one EVA agent (MACPO policy) for one timeslot.

int32 timeslot                 # index k of the slot the setpoint applies to
int64 stamp_ns                 # sender's time of publication, nanoseconds
string sender                  # name of the publishing node
uint16 eva_id                  # index of the EVA (the agent)
uint32 day                     # index of the simulated day (episode)
float64 power_kw               # aggregate grid-side power P_EVA^k, kW (+ = charging), before projection
float64 action                 # raw policy output in [-1, 1], mapped linearly onto the checkpoint's action range: [P_min, P_max] (eq. 7) or the safety interval
uint32 policy_version          # version of the policy weights that produced the action
uint8[] signature              # Ed25519 signature of the sender (docs/security.md): every other field, the type and the day
