"""``koopman-pendulum swingup``: learn a swing-up from data only (constrained Koopman MPC loop).

Modules: :mod:`~koopman_pendulum.swingup.options` (options; standard library only),
:mod:`~koopman_pendulum.swingup.config` (sizes),
:mod:`~koopman_pendulum.swingup.stages` (env, learning, replay frames),
:mod:`~koopman_pendulum.swingup.figures` (PNG and GIF), :mod:`~koopman_pendulum.swingup.report`
(results.json, summary.md, model), :mod:`~koopman_pendulum.swingup.job` (``run``).
"""
