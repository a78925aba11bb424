"""``koopman-pendulum rl``: RL against the Koopman route (see :mod:`.job`)."""
