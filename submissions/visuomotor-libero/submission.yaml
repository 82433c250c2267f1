name: visuomotor-libero
display_name: Visuomotor BC + DAgger (evabench reference)
authors:
- evabench developers
license: MIT
policy:
  entry: evabench.policies.visuomotor:VisuomotorPolicy
  kwargs:
    weights: policy.pt
  call_timeout: 10
observes:
  cameras:
  - name: agentview
    height: 128
    width: 128
  - name: wrist
    height: 128
    width: 128
  proprio: true
privileged: false
weights:
- path: policy.pt
  sha256: 57d2dedeb413566a6a430f1af475134b2e1d62ba8bf354daaf298e3073a3b0c0
notes: 'The learned reference: a CNN per camera (FiLM-conditioned on the instruction, spatial-softmax
  keypoints) and an MLP head, trained on this CPU by behaviour cloning of the oracle''s demonstrations
  and DAgger rounds labelled by the oracle (scripts/train_visuomotor.sh). It sees the agent-view and wrist
  cameras, the proprioception and the instruction; never the simulator''s object state. Training seed
  0.'
