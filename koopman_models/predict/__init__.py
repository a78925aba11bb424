"""Using a fitted predictor: rollouts, re-lifting, operating-point state space, error metrics.

===================  =====================================================================
:mod:`.rollout`      lifted rollouts, batched over trajectories
:mod:`.relift`       re-lifted rollouts (retract to the state, clip, lift every step)
:mod:`.statespace`   the linear model at an operating point (``control.StateSpace`` input)
:mod:`.metrics`      the paper's ε and ε_M, per-state errors
===================  =====================================================================
"""
