"""Planners built on the weight-conditioned meta-policies of :mod:`credtorch.nn` (learned, and checked: the
learned policy as the warm start of an exact solve), and the registry of every planner by name."""
