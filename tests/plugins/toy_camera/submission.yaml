name: toy_camera
display_name: A toy policy that looks at both cameras
authors: [evabench tests]
license: MIT
policy:
  entry: tests.plugins.toy_policies:ToyCameraPolicy
  kwargs: {gain: 3.0}
  call_timeout: 20
observes:
  cameras:
    - {name: agentview, height: 64, width: 64}
    - {name: wrist, height: 64, width: 64}
  proprio: true
privileged: false
notes: Its actions depend on both images, the proprio, the instruction and the step in the episode.
