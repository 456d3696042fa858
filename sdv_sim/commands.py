"""Low-level commands: what the local planner is executing at a frame (thesis 5.2)."""

from __future__ import annotations

from enum import IntEnum


class LowLevelCommand(IntEnum):
    """Ids are part of the dataset format; append only.

    CHANGE_LANE_* exist for compatibility with CARLA's RoadOption; sdv towns have one
    lane per direction, so the planner never emits them.
    """

    LANE_FOLLOW = 0
    LEFT = 1
    RIGHT = 2
    STRAIGHT = 3
    CHANGE_LANE_LEFT = 4
    CHANGE_LANE_RIGHT = 5
    STOP = 6

    @classmethod
    def parse(cls, name: str) -> LowLevelCommand:
        try:
            return cls[name.upper()]
        except KeyError:
            raise ValueError(f"unknown low-level command {name!r}; choose one of {', '.join(c.name for c in cls)}") from None


DECISIONS = (LowLevelCommand.LEFT, LowLevelCommand.RIGHT, LowLevelCommand.STRAIGHT)
