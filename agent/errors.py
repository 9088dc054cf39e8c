"""Exception types of the planner library."""


class PlannerInputError(ValueError):
    """Bad input to the planner (non-finite state, goal out of bounds, invalid parameters, ...)."""


class MapError(ValueError):
    """A map file that cannot be used (missing, truncated, not an OcTree, ...). The message names the file."""


class GuidanceError(ValueError):
    """A start or goal that cannot be flown (inside an obstacle, outside bounds, unreachable)."""
