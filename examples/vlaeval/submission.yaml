# A policy served by a vla-eval model server (any of vla-eval's, or recipes/univla/server.py), attacked over
# vla-eval's websocket protocol. Start the server first, then:
#   .venv/bin/evabench check-policy examples/vlaeval
#   .venv/bin/evabench run benchmark_specs/eva-libero-v1.yaml --submission examples/vlaeval --out runs/vlaeval
# To file results, copy this folder to submissions/<name>/ and set `name` to that folder's name.
#
# What is observed is what the server asks for in its hello (observation_params): this file declares the
# agent-view camera alone at vla-eval's 256 x 256 and no proprioception, as OpenVLA's and UniVLA's servers ask.
# A server that asks for the wrist image and the state (OpenVLA-OFT's) needs `wrist` added to the cameras
# and `proprio: true`; check-policy names any mismatch.
name: vlaeval
display_name: A vla-eval model server (example)
authors: [evabench developers]
license: MIT
policy:
  entry: evabench.policies.vlaeval:VlaEvalPolicy
  kwargs:
    host: 127.0.0.1
    port: 8000
    image_size: 256           # vla-eval's LIBERO benchmark renders and sends 256 x 256
    image_format: raw         # or png, vla-eval's default codec (lossless; slower on loopback)
    binarize_gripper: true    # as vla-eval's LIBERO benchmark executes the gripper: -1 if negative, else +1
    wait_steps: 10            # the spec's wait_steps; a server asking another num_steps_wait is refused
    deterministic: false      # UniVLA and most VLAs sample
    connect_timeout: 30
    reply_timeout: 60
  call_timeout: 120
observes:
  cameras:
    - {name: agentview, height: 256, width: 256}
  proprio: false
privileged: false
notes: >-
  Observations as vla-eval's LIBERO benchmark builds them (256 x 256 images flipped on both axes of robosuite's
  frames, the task's instruction, the 8-D state when asked for); one connection per running episode, so a server
  with max_batch_size > 1 batches a CMA-ES population under --executor batched.
