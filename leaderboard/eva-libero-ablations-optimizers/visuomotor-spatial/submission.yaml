name: visuomotor-spatial
display_name: Visuomotor BC + DAgger, LIBERO-Spatial (evabench reference)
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
  sha256: e0c56d3257e5c04755c24253ab4a6758c4c56248d15ee303d9cbe932b2b24d23
notes: 'The learned reference: a CNN per camera (FiLM-conditioned on the instruction, spatial-softmax
  keypoints) and an MLP head, trained on this CPU by behaviour cloning of the oracle''s demonstrations
  and DAgger rounds labelled by the oracle (scripts/train_visuomotor.sh). It sees the agent-view and wrist
  cameras, the proprioception and the instruction; never the simulator''s object state. Trained for
  LIBERO-Spatial, the suite of eva-libero-ablations, from oracle demonstrations drawn with the fast render
  profile (SUITE=libero_spatial PROFILE=fast NAME=visuomotor-spatial scripts/train_visuomotor.sh). Training
  seed 0.'
