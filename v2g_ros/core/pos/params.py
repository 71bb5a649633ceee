"""Parameters of the PoS-inspired allocator's stake, consensus and ledger (paper Section III-B).

The paper names the mechanisms (stake locked as battery energy, proposer selection by energy, age
and randomness, BFT validation, rewards and slashing) but gives no number for any of them. Every
value below is therefore our choice; docs/pos.md gives the reasoning. `PosParams.from_dict` takes
the `pos:` mapping of a scenario config (unknown keys and broken rules fail naming key and value).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from v2g_ros.core.inputs import N_EV_RANGE

# Plausible upper bounds (docs/data_formats.md, "Plausible ranges"): the tolerances are
# floating-point and metering slack, far below a charger's kW; a slot affords a handful of rounds;
# a committee is at most the largest plausible fleet.
MAX_FLOAT_TOLERANCE_KW = 1.0
MAX_DEVIATION_TOLERANCE_KW = 100.0
MAX_ROUNDS = 100
MAX_COMMITTEE_SIZE = int(N_EV_RANGE.high)


@dataclass(frozen=True)
class PosParams:
    # Stake: fraction of the arrival energy an EV locks. 5 % of a 24 kWh pack at SOC 0.5 is 0.6 kWh,
    # small enough that losing all of it never threatens the departure target (it is an accounting
    # claim, not energy removed from the battery; docs/pos.md).
    stake_fraction: float = 0.05
    # Selection weight = stake * health factor; the health factor maps SOH linearly from
    # soh_end_of_life_pct (-> health_floor) to 100 % (-> 1). 80 % is the paper's SOH_min (eq. 4).
    soh_end_of_life_pct: float = 80.0
    # An EV at end of life keeps a quarter of a new battery's weight: aged batteries are favoured
    # less but never excluded (fairness; docs/pos.md).
    health_floor: float = 0.25
    # Committee: validators sampled by stake without replacement from the plugged-in EVs other than
    # the proposer. 0 = all of them: the deterministic BFT bound (an EVA of 127 EVs votes in well
    # under a millisecond). For large EVAs a sample (e.g. 64) trades it for a small, computed
    # probability of a stalled round (docs/pos.md, "Committee size").
    committee_size: int = 0
    # BFT quorum: strictly more than this fraction of the committee stake must approve.
    quorum_fraction: float = 2.0 / 3.0
    # Rounds per slot before the allocator applies its own allocation (a slot must finish in time).
    max_rounds: int = 4
    # Validation tolerances (kW): floating-point slack of the sum and bound checks, and of the
    # check that the proposal follows the allocation rule (allocate_eva_power).
    sum_tolerance_kw: float = 1e-6
    bound_tolerance_kw: float = 1e-9
    rule_tolerance_kw: float = 1e-6
    # Metering slack before a delivery counts as a deviation: 0.1 kW is ~1.7 % of the 6 kW charger,
    # above the ~1 % accuracy class of AC charger meters (MID class B), docs/pos.md.
    deviation_tolerance_kw: float = 0.1
    # Slashed fraction of the current stake per offence (docs/pos.md).
    slash_deviation_fraction: float = 0.1
    slash_early_departure_fraction: float = 0.5
    slash_invalid_approval_fraction: float = 0.2
    slash_invalid_proposal_fraction: float = 0.2
    # Share of the EVA's cost savings versus uncontrolled charging paid out to its EVs at day end.
    savings_share: float = 0.5

    def __post_init__(self) -> None:
        unit_interval = ("stake_fraction", "health_floor", "slash_deviation_fraction",
                         "slash_early_departure_fraction", "slash_invalid_approval_fraction",
                         "slash_invalid_proposal_fraction", "savings_share")
        for name in unit_interval:
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"pos.{name} = {value!r}: must lie in [0, 1]")
        if not 0.5 <= self.quorum_fraction < 1.0:
            raise ValueError(f"pos.quorum_fraction = {self.quorum_fraction!r}: must lie in [0.5, 1)")
        if not 0.0 <= self.soh_end_of_life_pct < 100.0:
            raise ValueError(f"pos.soh_end_of_life_pct = {self.soh_end_of_life_pct!r}: must lie in [0, 100)")
        if not 0 <= self.committee_size <= MAX_COMMITTEE_SIZE:
            raise ValueError(f"pos.committee_size = {self.committee_size!r}: must lie in [0, {MAX_COMMITTEE_SIZE}]")
        if not 1 <= self.max_rounds <= MAX_ROUNDS:
            raise ValueError(f"pos.max_rounds = {self.max_rounds!r}: must lie in [1, {MAX_ROUNDS}]")
        for name in ("sum_tolerance_kw", "bound_tolerance_kw", "rule_tolerance_kw", "deviation_tolerance_kw"):
            high = MAX_DEVIATION_TOLERANCE_KW if name == "deviation_tolerance_kw" else MAX_FLOAT_TOLERANCE_KW
            if not 0 <= getattr(self, name) <= high:  # NaN fails too
                raise ValueError(f"pos.{name} = {getattr(self, name)!r}: must lie in [0, {high:g}] kW")

    @classmethod
    def from_dict(cls, values: dict | None) -> "PosParams":
        values = dict(values or {})
        known = {f.name: f.type for f in fields(cls)}
        unknown = sorted(set(values) - set(known))
        if unknown:
            raise ValueError(f"pos: unknown key(s) {unknown}; known keys: {sorted(known)}")
        converted = {}
        for name, value in values.items():
            kind = int if name in ("committee_size", "max_rounds") else float
            if isinstance(value, (int, float)) and not isinstance(value, bool) and not math.isfinite(value):
                raise ValueError(f"pos.{name} = {value!r}: must be finite (no NaN or inf)")
            if isinstance(value, bool) or not isinstance(value, (int, float)) or (kind is int and value != int(value)):
                raise ValueError(f"pos.{name} = {value!r}: must be a {kind.__name__}")
            converted[name] = kind(value)
        return cls(**converted)
