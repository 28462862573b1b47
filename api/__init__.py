"""swarmplan.api: the control-center service and the composition root (nothing imports it)."""
