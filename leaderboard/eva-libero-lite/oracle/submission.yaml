name: oracle
display_name: Oracle (privileged scripted expert)
authors: [evabench developers]
license: MIT
policy:
  entry: evabench.policies.oracle:OraclePolicy
  call_timeout: 10
observes:
  cameras: []
  proprio: true
privileged: true
notes: >
  The feasibility reference. It reads object, fixture and region poses from the
  simulator and plans approach, grasp, lift, carry and place with delta
  end-effector actions, reactively (its action depends only on the current
  state and the goal). It sees no camera, so illumination and patch variations
  cannot touch it: a failure under them would point at the scene, not at
  perception. Under a rotation it grasps the object as it lies.
