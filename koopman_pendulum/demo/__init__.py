"""``koopman-pendulum demo``: excited rollouts on the simulator (see :mod:`.job`)."""
