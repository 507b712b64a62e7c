"""Dempster–Shafer evidence on one question: is this candidate a defect?

Written by hand (no library in the stack does evidence theory). The frame of discernment is
{defect, clear}; a source's mass function gives mass to {defect}, to {clear} and to the whole
frame (``uncertain``: the source cannot tell). Sources are combined by Dempster's rule, the
conflict K (mass the sources put on contradicting answers) renormalised away and reported.
Shafer's discounting turns a source of reliability ``r`` into one that says ``r`` of what it said
and leaves the rest uncertain: a frame taken under a harsh, shadowed light says less.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import reduce


@dataclass(frozen=True)
class Mass:
    defect: float = 0.0
    clear: float = 0.0
    uncertain: float = 1.0

    def __post_init__(self):
        total = self.defect + self.clear + self.uncertain
        if min(self.defect, self.clear, self.uncertain) < -1e-12 or abs(total - 1.0) > 1e-9:
            raise ValueError(f"masses must be >= 0 and sum to 1: {self}")

    @classmethod
    def saying(cls, defect: bool, strength: float) -> "Mass":
        """A source that answers ``defect`` (or clear) with belief ``strength``, unsure otherwise."""
        s = min(max(float(strength), 0.0), 1.0)
        return cls(s, 0.0, 1.0 - s) if defect else cls(0.0, s, 1.0 - s)

    def discounted(self, reliability: float) -> "Mass":
        r = min(max(float(reliability), 0.0), 1.0)
        return Mass(r * self.defect, r * self.clear, 1.0 - r * (self.defect + self.clear))

    @property
    def belief(self) -> float:
        """Bel({defect}); its plausibility is 1 - Bel({clear})."""
        return self.defect

    @property
    def plausibility(self) -> float:
        return self.defect + self.uncertain


def conflict(a: Mass, b: Mass) -> float:
    return a.defect * b.clear + a.clear * b.defect


def combine(a: Mass, b: Mass) -> tuple[Mass, float]:
    """Dempster's rule for two sources: (combined mass, conflict K). Total conflict (K = 1: one
    source certain of defect, the other certain of clear) has no combination: a ValueError."""
    k = conflict(a, b)
    if k >= 1.0 - 1e-12:
        raise ValueError(f"the sources contradict each other completely: {a} vs {b}")
    norm = 1.0 - k
    defect = (a.defect * b.defect + a.defect * b.uncertain + a.uncertain * b.defect) / norm
    clear = (a.clear * b.clear + a.clear * b.uncertain + a.uncertain * b.clear) / norm
    return Mass(defect, clear, 1.0 - defect - clear), k


def combine_all(masses: list[Mass]) -> tuple[Mass, float]:
    """All sources by Dempster's rule (associative and commutative: the order does not matter).
    The conflict is the total one, 1 - prod(1 - K_i) over the pairwise steps (the mass the
    unnormalised conjunctive combination puts on the empty set)."""
    if not masses:
        return Mass(), 0.0

    def step(acc: tuple[Mass, float], m: Mass) -> tuple[Mass, float]:
        combined, k = combine(acc[0], m)
        return combined, 1.0 - (1.0 - acc[1]) * (1.0 - k)

    return reduce(step, masses[1:], (masses[0], 0.0))
