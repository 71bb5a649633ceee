"""How an EV acts as proposer and validator in the in-process consensus: honest, or Byzantine.

Honest EVs propose the allocation rule's result and vote the honest verdict. Byzantine EVs (for
the robustness tests and evaluation) propose biased, out-of-bounds or mis-scaled
allocations and vote at random or against the honest verdict. A Byzantine EV draws its random
choices from its own seeded Generator.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from v2g_ros.core.pos.consensus import SlotContext

PROPOSAL_ATTACKS = ("honest", "biased", "out_of_bounds", "scaled")
VOTE_ATTACKS = ("honest", "random", "against")


class HonestEv:
    def propose(self, ev_index: int, context: SlotContext) -> np.ndarray:
        return context.rule_allocation.power_kw

    def vote(self, honest_approve: bool) -> bool:
        return honest_approve


@dataclass
class ByzantineEv:
    """proposal: one of PROPOSAL_ATTACKS; vote: one of VOTE_ATTACKS."""

    proposal: str = "biased"
    vote_mode: str = "against"
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))

    def __post_init__(self) -> None:
        if self.proposal not in PROPOSAL_ATTACKS or self.vote_mode not in VOTE_ATTACKS:
            raise ValueError(f"ByzantineEv(proposal={self.proposal!r}, vote_mode={self.vote_mode!r}): "
                             f"proposal must be one of {PROPOSAL_ATTACKS}, vote_mode one of {VOTE_ATTACKS}")

    def propose(self, ev_index: int, context: SlotContext) -> np.ndarray:
        power = context.rule_allocation.power_kw.copy()
        if self.proposal == "biased":
            # Take 1 kW more for itself and from the others evenly, keeping the sum: plausible-
            # looking, possibly inside every bound, but not the rule's split.
            extra = 1.0
            power[ev_index] += extra
            others = np.asarray(context.plugged, dtype=bool).copy()
            others[ev_index] = False
            if others.any():
                power[others] -= extra / others.sum()
        elif self.proposal == "out_of_bounds":
            power[ev_index] = context.p_charge_max_kw[ev_index] + 5.0
        elif self.proposal == "scaled":
            power = 1.25 * power + 0.5
        return power

    def vote(self, honest_approve: bool) -> bool:
        if self.vote_mode == "random":
            return bool(self.rng.random() < 0.5)
        if self.vote_mode == "against":
            return not honest_approve
        return honest_approve
