"""The closed loop of one mission: the control center that wires it (``control``), the run's
state in plan time (``run``, ``visits``), the planner pool, launches, flights, decisions to
replan, operator actions, homing and the reconciler after a restart."""
