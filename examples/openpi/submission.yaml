name: openpi
display_name: pi0.5 (LIBERO) served by openpi
authors: [Your Name]
license: Apache-2.0
links: {code: "https://github.com/Physical-Intelligence/openpi"}
policy:
  entry: evabench.policies.remote:RemotePolicy
  kwargs:
    host: 127.0.0.1
    port: 8000
    cameras: [agentview, wrist]
    render_size: 256  # what openpi's LIBERO example renders...
    image_size: 224  # ...and sends, padded to square
  call_timeout: 120
observes:
  cameras:
    - {name: agentview, height: 256, width: 256}
    - {name: wrist, height: 256, width: 256}
  proprio: true
privileged: false
notes: Start the server first (openpi's scripts/serve_policy.py, or evabench serve for a local check).
