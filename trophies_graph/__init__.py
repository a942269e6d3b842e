"""trophies_graph: a GTSAM factor-graph back-end for 4D reconstruction of people, places and cameras.

Conventions (docs/ARCHITECTURE.md): metres, seconds, radians, pixels; float64; world z up;
camera frame OpenCV (x right, y down, z forward); poses named ``a_T_b`` map frame b to frame a;
cameras stored as ``w_T_c``.
"""

from trophies_graph.errors import InputError, TrophiesGraphError

__version__ = "0.1.0"
__all__ = ["InputError", "TrophiesGraphError", "__version__"]
