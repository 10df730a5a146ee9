"""Re-export of :mod:`gpc_msgs_py.params_file` (parameter files are part of the contract every node shares)."""
from gpc_msgs_py.params_file import (  # noqa: F401
    ParamFileError, key_matches, load_param_file, name_segments, node_parameters,
)
