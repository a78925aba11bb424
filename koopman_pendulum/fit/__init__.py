"""``koopman-pendulum fit``: a model from a rig's log or a Minari dataset."""
