name: still
display_name: A policy that holds the arm still
authors: [evabench tests]
license: MIT
policy:
  entry: tests.plugins.faulty:StillPolicy
  call_timeout: 10
observes:
  cameras: []
  proprio: true
privileged: false
notes: Never moves, so every episode fails.
