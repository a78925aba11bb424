"""``koopman-pendulum reproduce``: the paper's study end to end (see :mod:`.job`)."""
