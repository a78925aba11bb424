"""Model files: versioned ``.npz`` + JSON state (:mod:`.files`), the model's state dict
(:mod:`.model_state`), :func:`load_model` (:mod:`.loading`) and Minari datasets (:mod:`.minari`).

The names of :mod:`.files` are re-exported here (``from koopman_models.io import read_state``
keeps working).
"""

from koopman_models.io.files import (
    ATTRIBUTES,
    FLOAT_ARRAYS,
    FORMAT_NAME,
    FORMAT_VERSION,
    INT_ARRAYS,
    READABLE_VERSIONS,
    invalid_file,
    read_state,
    write_state,
)

__all__ = [
    "ATTRIBUTES",
    "FLOAT_ARRAYS",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "INT_ARRAYS",
    "READABLE_VERSIONS",
    "invalid_file",
    "read_state",
    "write_state",
]
