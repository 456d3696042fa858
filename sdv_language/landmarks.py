"""Landmark choice (thesis Figure 5.3) with an ambiguity rule.

Thesis: stand at the route point 15 m before the decision junction, take the buildings
visible in the driver camera, choose the closest. sdv adds what a careful human needs:
  * the building must be recognisable (enough pixels) and belong to the junction (its
    walls within `JUNCTION_RADIUS_M` of the junction centre);
  * if its description also fits a building visible from 15 m before any junction the
    route passes earlier, a person would turn too early: that building is refused and
    the next closest one tried; if none is left, the instruction does not name a
    building (it counts junctions instead, or says "next junction").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

VIEW_DISTANCE_M = 15.0
MIN_PIXELS = 150  # at 400x176: roughly a 12x12 pixel patch
JUNCTION_RADIUS_M = 30.0


@dataclass(frozen=True)
class Seen:
    """A building seen from a viewpoint (from the sim's ground-truth segmentation)."""

    id: int
    description: str
    pixels: int
    distance_m: float
    center: tuple[float, float] = (0.0, 0.0)
    footprint: tuple[float, float, float, float] | None = None


def _near_junction(s: Seen, junction_xy: tuple[float, float]) -> bool:
    if s.footprint is None:
        return True
    x0, y0, x1, y1 = s.footprint
    jx, jy = junction_xy
    dx = max(x0 - jx, 0.0, jx - x1)
    dy = max(y0 - jy, 0.0, jy - y1)
    return math.hypot(dx, dy) <= JUNCTION_RADIUS_M


def choose_landmark(
    at_decision: list[Seen],
    before: list[list[Seen]],
    junction_xy: tuple[float, float] | None = None,
    min_pixels: int = MIN_PIXELS,
) -> tuple[Seen | None, list[tuple[Seen, str]]]:
    """The landmark for a decision, and the candidates refused with the reason.

    `at_decision`: buildings seen 15 m before the decision junction; `before`: for each
    junction the route passes earlier, the buildings seen 15 m before it.
    """
    earlier = {s.description for view in before for s in view}
    refused: list[tuple[Seen, str]] = []
    for s in sorted(at_decision, key=lambda s: (s.distance_m, s.id)):
        if s.pixels < min_pixels:
            refused.append((s, "too small to recognise"))
            continue
        if junction_xy is not None and not _near_junction(s, junction_xy):
            refused.append((s, "not at the junction"))
            continue
        if s.description in earlier:
            refused.append((s, "ambiguous: the same description is visible at an earlier junction"))
            continue
        return s, refused
    return None, refused
