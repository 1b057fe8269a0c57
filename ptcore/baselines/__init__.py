"""State-of-the-art baselines the paper compares policy transportation with.

Trajectory methods transport the demonstration itself, node by node: they give no map of the
space, so they cannot transport velocities, orientations or arbitrary points (the velocities of a
transported trajectory can only be re-differentiated from it):

- :class:`LaplacianEditing` (LE) -- chain or ring graph, Hungarian keypoint-to-node assignment;
- :class:`ReshapedKMP` -- the paper's time-indexed deformation X_hat = X + phi(t), with a GP over t;
- :class:`TPGMM` -- task-parameterised GMM with GMR, product of Gaussians over frames (m demos);
- :class:`DMP` -- a discrete dynamic movement primitive with start and goal adaptation;
- :class:`RigidPerObject` -- MimicGen's: segments cut where the contact changes, each moved rigidly
  with the object it acts on (``pt generate --method rigid-per-object``).

The affine-only baseline is ``PolicyTransport(method="affine")`` (a map; it transports everything).

All five share one signature (:mod:`ptcore.baselines.contract`): ``fit(trajectory, source,
target)`` with the two scenes as :class:`Scene` (keypoints, frames, start / goal), then
``rollout(n_points=None)``, the transported trajectory; :data:`BASELINES` names them.
"""

from ptcore.baselines.contract import Scene, TrajectoryBaseline
from ptcore.baselines.dmp import DMP
from ptcore.baselines.kmp import ReshapedKMP
from ptcore.baselines.laplacian import LaplacianEditing
from ptcore.baselines.rigid_segments import RigidPerObject
from ptcore.baselines.tpgmm import TPGMM

__all__ = [
    "BASELINES",
    "DMP",
    "LaplacianEditing",
    "ReshapedKMP",
    "RigidPerObject",
    "Scene",
    "TPGMM",
    "TrajectoryBaseline",
]

#: every trajectory baseline by name, each with fit(trajectory, source, target) and rollout(n_points)
BASELINES = {
    "laplacian": LaplacianEditing,
    "kmp": ReshapedKMP,
    "tpgmm": TPGMM,
    "dmp": DMP,
    RigidPerObject.method: RigidPerObject,
}

# label-transport baselines that pt generate runs in place of a map (--method NAME)
LABEL_METHODS = {RigidPerObject.method: RigidPerObject}
