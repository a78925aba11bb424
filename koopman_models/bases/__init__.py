"""Observables: multi-index sets, orthogonal polynomial families, function embeddings, the basis.

=====================  ==================================================================
:mod:`.indices`        p-q and full-tensor multi-index sets; the fit's set, sized first
:mod:`.polynomials`    univariate orthogonal families (Hermite, Legendre, Laguerre, ...)
:mod:`.embeddings`     trigonometric and named function embeddings of the state
:mod:`.basis`          affine scaling, the tensor-product basis Ψ, lifting of training data
=====================  ==================================================================
"""
