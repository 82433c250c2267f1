name: nan
display_name: A policy that returns NaN on its third call
authors: [evabench tests]
license: MIT
policy:
  entry: tests.plugins.faulty:NaNPolicy
  kwargs: {after: 2}
  call_timeout: 10
observes:
  cameras: []
  proprio: true
privileged: false
notes: Moves the gripper towards a point above the table.
