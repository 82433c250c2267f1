"""The reference policy `oracle`: a privileged, reactive scripted expert.

It reads the simulator's object, region and joint state (a privileged
observation, no cameras) and the task's BDDL goal, and drives LIBERO's OSC_POSE
controller with proportional commands. Nothing is timed or replayed: every step
it re-derives where the episode stands from the observation alone (which goal
predicate is unmet, is its object in the hand, is the hand above the grasp,
is the object above its destination ...) and acts on that, so it can take over
from any state another policy left.

Pick and place ("on" and "in" goals) is handled for every movable object: the
grasp is chosen from the object's current pose and collision box (a top-down
pinch across the narrowest horizontal width that fits the fingers, shifted
along the object when the hand would come down on a neighbour; across the rim
of a wide object such as a bowl or mug; or a known handle, the moka pot's), so
a tipped-over or turned object is grasped as it now lies. The hand keeps within
the arm's reach, which it derives from the joint angles (Panda kinematics), and
backs off when the elbow reaches a stop. "close" pushes a LIBERO cabinet drawer
shut; "turnon"/"turnoff" pinch the flat stove's knob and turn the wrist. Not
handled: "open" (the fingers do not fit behind a drawer handle from above) and
the microwave's door; see `HANDLED_PREDICATES`.

The only state kept between steps is derived bookkeeping: how many steps in a
row the gripper has been commanded closed, the previous gripper width and hand
height (to tell a settled grasp or a blocked descent), a short wait after a
release, and a count of failed grasps (each retry takes another grasp). A fresh
policy, or one handed an episode half way, acts the same after a few steps.
"""

from evabench.policies.oracle.geometry import Box, View, category, quat_wxyz_to_mat, rotation_vector, top_down
from evabench.policies.oracle.policy import HANDLED_PREDICATES, OraclePolicy

__all__ = ["HANDLED_PREDICATES", "Box", "OraclePolicy", "View", "category", "quat_wxyz_to_mat", "rotation_vector",
           "top_down"]  # fmt: skip
