"""Old home of the course code (release 0.1.0), kept so its imports work.

The code is split along its sections: :mod:`uav_env.geometry` (actions, splits, obstacle kinds, course,
layout), :mod:`uav_env.flight` (the dynamics), :mod:`uav_env.solver` (the lattice solver),
:mod:`uav_env.layouts` (the generator with repair) and :mod:`uav_env.appearance` (the randomisation table).
Every top-level name of those modules, private ones included, is re-exported here.
"""

# Public names: everything each module defines; private ones by name (tests and older code import some).
from uav_env.appearance import *  # noqa: F403
from uav_env.flight import *  # noqa: F403
from uav_env.geometry import *  # noqa: F403
from uav_env.layouts import *  # noqa: F403
from uav_env.layouts import _add_motion, _overlaps, _path_blockers, _quantize, _random_path, _repair, _size_of  # noqa: F401
from uav_env.solver import *  # noqa: F403
from uav_env.solver import _backtrack, _move_tables, _solve_static  # noqa: F401
