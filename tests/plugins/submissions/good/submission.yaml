name: good
display_name: A well-behaved toy policy
authors: [evabench tests]
license: MIT
policy:
  entry: tests.plugins.faulty:GoodPolicy
  kwargs: {gain: 4.0}
  call_timeout: 10
observes:
  cameras: []
  proprio: true
privileged: false
notes: Moves the gripper towards a point above the table.
