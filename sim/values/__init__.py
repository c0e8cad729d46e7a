"""What a UAV can compute from its own row and the messages it receives: queue values, the risk
forecast and the actions' value features (never the planner or the reference policies)."""
