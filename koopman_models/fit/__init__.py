"""Fitting the lifted predictor ``z+ = A z + B u + Σ u_i N_i z`` and its recovery ``x = C z``.

=======================  ================================================================
:mod:`.least_squares`    one QR of the lifted data, dependent columns dropped, ridge
:mod:`.pruning`          polynomial-accuracy pruning (the paper's eqs. 11-13) and refit
:mod:`.stability`        stable fits (whitened, SOC) and data-free stabilisation of ``A``
:mod:`.multistep`        multi-step refinement on open-loop windows
:mod:`.symmetry`         mirror-image augmentation of the training data
:mod:`.state_recovery`   the state-recovery matrix ``C``
=======================  ================================================================
"""
