"""Decision-level fusion of a candidate anomaly's 2-D and 3-D evidence (paper Sec. II-B: evidence
theory, to compensate for illumination variations and shadows).

The sources, one mass function each (``dempster.Mass``):
- every frame that saw the candidate: it flagged (at least ``flagged_share`` of the candidate's
  cells it judged) -> {defect}, else -> {clear}, with ``frame_strength``, discounted by the frame's
  lighting reliability (``edges.lighting_reliability``: a frame under a harsh, shadowed light says
  less) and by how much of the candidate it judged (``view_weight``); its "defect" also by what
  ``merge`` knows the frame could not (``SurfaceVotes._evidence``: pixels put on the wall by
  assumption, an outline that was a frame's edge);
- the 3-D relief (sharp depth changes in the fused stereo + laser depth) over the candidate: where
  at least ``relief_share`` of it stands out -> {defect} with ``relief_strength``; flat -> {clear}
  with only ``flat_strength``: discoloration is flat, so flatness is weak evidence.
Dempster's rule combines them; the candidate is a defect when Bel(defect) > Pl(clear) = 1 - Bel(defect)
(``rule="dominance"``, interval dominance: even the least probability the evidence allows for a
defect beats the most it allows for none; seed 3's lone frame under a harsh light, Bel 0.11 against
0.09, is no defect), or, with ``rule="belief"``, when Bel(defect) > Bel(clear). The 2-D
decision alone (the vote of ``merge``) is what every candidate already passed: fusion can only
take candidates away, and ``tests/test_anomalies.py`` measures that it takes the shadows' and not
the anomalies.
"""
from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from components.anomalies.dempster import Mass, combine_all


class FusionConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    decision: Literal["fused", "2d"] = Field("fused", description="2d: every candidate of the 2-D vote is a defect")
    rule: Literal["dominance", "belief"] = Field("dominance", description="fused: Bel(defect) > Pl(clear) "
                                                 "(dominance) or > Bel(clear) (belief)")
    frame_strength: float = Field(0.6, gt=0, lt=1, description="one frame's say, fully reliable")
    flagged_share: float = Field(0.3, gt=0, le=1, description="a frame flagging this share of a candidate says defect")
    relief_share: float = Field(0.3, gt=0, le=1)
    relief_strength: float = Field(0.7, gt=0, lt=1)
    flat_strength: float = Field(0.1, ge=0, lt=1, description="flat is weak evidence: stains and hairline cracks are flat")
    full_view: float = Field(0.33, gt=0, le=1, description="a frame that judged this share of a candidate has its "
                             "full say; less, proportionally less")
    least_view: float = Field(0.05, ge=0, lt=1, description="a frame that judged less of a candidate has no say")
    outline: bool = Field(True, description="the frames' 'defect' is discounted by the share of the candidate's "
                          "outline they saw as its own (not a frame's edge, nor the wall's end in it): merge._evidence")


def view_weight(judged_share: float, cfg: FusionConfig) -> float:
    """How much of a frame's say it has on a candidate of which it judged ``judged_share``."""
    if judged_share < cfg.least_view:
        return 0.0
    return min(1.0, judged_share / cfg.full_view)


def frame_mass(flagged_share: float, reliability: float, cfg: FusionConfig) -> Mass:
    return Mass.saying(flagged_share >= cfg.flagged_share, cfg.frame_strength).discounted(reliability)


def relief_mass(relief_share: float, cfg: FusionConfig) -> Mass:
    if relief_share >= cfg.relief_share:
        return Mass.saying(True, cfg.relief_strength)
    return Mass.saying(False, cfg.flat_strength)


def fuse(frames: list[tuple[float, float]], relief_share: float | None, cfg: FusionConfig) -> tuple[Mass, float, bool]:
    """(combined mass, conflict, defect?) from the frames' (flagged share, reliability) and the
    relief share (None: no 3-D evidence)."""
    masses = [frame_mass(share, r, cfg) for share, r in frames]
    if relief_share is not None:
        masses.append(relief_mass(relief_share, cfg))
    m, k = combine_all(masses)
    if cfg.decision == "2d":
        return m, k, True
    if cfg.rule == "belief":
        return m, k, m.defect > m.clear
    return m, k, m.defect > 1.0 - m.defect
