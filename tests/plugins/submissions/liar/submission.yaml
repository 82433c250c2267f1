name: liar
display_name: Claims privileged state it does not use
authors: [evabench tests]
license: MIT
policy:
  entry: tests.plugins.faulty:GoodPolicy
  kwargs: {gain: 4.0}
  call_timeout: 10
observes:
  cameras: []
  proprio: true
privileged: true
notes: Moves the gripper towards a point above the table.
