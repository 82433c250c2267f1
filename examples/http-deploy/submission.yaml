# An OpenVLA LIBERO fine-tune served by OpenVLA's own deploy server (vla-scripts/deploy.py of
# openvla/openvla), attacked over HTTP: nothing of the model runs inside evabench.
#
#   on the GPU machine:  python vla-scripts/deploy.py --openvla_path openvla/openvla-7b-finetuned-libero-spatial --port 8000
#   here:                evabench check-policy examples/http-deploy
#                        evabench run benchmark_specs/smoke.yaml --submission examples/http-deploy --out runs/http-deploy
#
# The client sends what OpenVLA's LIBERO eval feeds the model: the agentview rendered at 256, turned
# 180 degrees, JPEG round trip, Lanczos3 to 224, centre crop; the task's instruction; unnorm_key
# "<suite>_no_noops"; and it maps the reply's gripper as the eval does (see evabench/policies/deploy.py).
#
# For OpenVLA-OFT's deploy server (moojink/openvla-oft, port 8777, started with --unnorm_key and
# --center_crop True), use `preset: openvla-oft, port: 8777`, add the wrist camera at 256 x 256 and
# `proprio: true`: it sends both images and the 8-D state, and executes each chunk of 8 actions whole.
name: http-deploy
display_name: OpenVLA (LIBERO fine-tune) behind OpenVLA's deploy server
authors: [evabench examples]
license: MIT
links:
  code: https://github.com/openvla/openvla
policy:
  entry: evabench.policies.deploy:DeployServerPolicy
  kwargs:
    preset: openvla
    host: 127.0.0.1
    port: 8000
    reply_timeout: 60
  call_timeout: 90
observes:
  cameras:
    - {name: agentview, height: 256, width: 256}
  proprio: false
privileged: false
notes: >-
  OpenVLA 7B fine-tuned on LIBERO, served by vla-scripts/deploy.py (FastAPI, json-numpy over POST /act).
  Its GPU inference is not declared deterministic.
