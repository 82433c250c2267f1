name: still-erring
display_name: A policy that holds the arm still and errs once
authors: [evabench tests]
license: MIT
policy:
  entry: tests.plugins.faulty:StillPolicy
  kwargs: {error_in: ["4-best/libero_spatial/00/rotation/-/0001"]}
  call_timeout: 10
observes:
  cameras: []
  proprio: true
privileged: false
notes: Never moves, so every episode fails; its second Best episode raises.
