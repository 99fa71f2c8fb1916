"""Importers: recorded trajectories (arrays, CSV, the LASA ``.mat`` layout, robomimic HDF5) as
:class:`~lyapunov_policy.demos.dataset.Demonstrations`.

Each importer is a classmethod of ``Demonstrations`` (``Demonstrations.from_csv(path)``); the
functions here take the class as their first argument so that ``dataset.py`` can delegate to
them without an import cycle. Every importer follows the dataset's conventions:

* a trajectory of N+1 positions (L_k = N+1 rows, d columns, m) carries N **segment
  velocities** v_n = (x_{n+1} − x_n) / (t_{n+1} − t_n) and the velocity 0 on its last row
  (recorded velocities, where a file has them, are used instead, their last row set to 0);
* each trajectory may have its **own time step**: the dataset's ``dt`` is then the mean of the
  per-trajectory steps and ``metadata["dt_per_demo"]`` lists each one (s), as
  :func:`~lyapunov_policy.demos.lasa.load_lasa` does;
* the goal is given, or the scene's goal, or else the mean of the trajectories' end points;
  ``goal_tolerance`` (m) checks that every trajectory ends that close to it and
  ``snap_to_goal`` moves each last point onto the goal.

A bad file raises :class:`~lyapunov_policy.errors.DatasetError` naming the file and the problem.

One module per format: :mod:`.trajectories` (arrays, and the helpers every importer shares),
:mod:`.tabular` (CSV), :mod:`.lasa_mat` (the LASA ``.mat`` layout), :mod:`.hdf5` (robomimic).
"""

from lyapunov_policy.demos.importers.hdf5 import HDF5_HINT, ROBOMIMIC_POSITION_KEY, from_hdf5
from lyapunov_policy.demos.importers.lasa_mat import from_lasa_mat
from lyapunov_policy.demos.importers.tabular import from_csv
from lyapunov_policy.demos.importers.trajectories import from_trajectories

__all__ = [
    "HDF5_HINT",
    "ROBOMIMIC_POSITION_KEY",
    "from_csv",
    "from_hdf5",
    "from_lasa_mat",
    "from_trajectories",
]
