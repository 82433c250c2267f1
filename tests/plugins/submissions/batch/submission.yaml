name: batch
display_name: The toy policy with act_batch
authors: [evabench tests]
license: MIT
policy:
  entry: tests.plugins.faulty:BatchPolicy
  kwargs: {gain: 4.0}
  call_timeout: 10
observes:
  cameras: []
  proprio: true
privileged: false
notes: Moves the gripper towards a point above the table.
