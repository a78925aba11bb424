"""Model files: versioned ``.npz`` + JSON state (:mod:`.files`), the model's state dict
(:mod:`.model_state`), :func:`load_model` (:mod:`.loading`) and Minari datasets (:mod:`.minari`).

The names of :mod:`.files` are re-exported here (``from koopman_models.io import read_state``
keeps working).
"""

from koopman_models.io import files
from koopman_models.io.files import *  # noqa: F403

__all__ = list(files.__all__)
