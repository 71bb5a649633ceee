# New policy weights broadcast by the trainer to the eva_agent nodes.

int32 timeslot                 # slot at which the update was issued (-1 between days)
int64 stamp_ns                 # sender's time of publication, nanoseconds
string sender                  # name of the publishing node
uint32 version                 # monotonically increasing policy version
string format                  # encoding of weights, e.g. "torch-state-dict"
uint8[] weights                # serialised weights
string sha256                  # hex SHA-256 of weights, checked before loading
uint8[] signature              # Ed25519 signature of the sender (docs/security.md): every other field, the type and the day
