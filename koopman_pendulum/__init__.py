"""The experiments of the koopman-pendulum distribution: one subpackage per job.

``koopman-pendulum <job>`` (:mod:`koopman_pendulum.cli`) runs them; ``scripts/`` holds thin entry
points only. The package has a distinctive name so that installing the distribution never adds a
generic top-level ``scripts`` package to site-packages. Each job is split the same way:

- ``options``: ``add_arguments(parser)``, the job's command-line options (imports only the
  standard library, so that the CLI builds its parsers without numpy);
- ``config``: frozen dataclasses ``FULL`` / ``QUICK``, with the library constants they need;
- ``stages``: the computations;
- ``report``: markdown, JSON and CSV outputs through :mod:`koopman_pendulum.reporting`;
- ``job``: ``run(args)``, the order of the stages.

Nothing is imported here, to keep ``koopman-pendulum --help`` fast.
"""
