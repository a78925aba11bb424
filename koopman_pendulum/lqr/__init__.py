"""``koopman-pendulum lqr``: LQR controllers on a learned Koopman model (see :mod:`.job`)."""
