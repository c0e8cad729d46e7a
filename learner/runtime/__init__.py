"""What a UAV process runs, numpy only: the shipped actor, the flat actor, the policy wrapper and
the message budget it decides under."""
