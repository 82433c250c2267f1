name: visuomotor-at
display_name: Visuomotor BC + DAgger + adversarial fine-tuning (evabench reference)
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
  sha256: 4a25d873d78372dd57cbea83d6e5769956e4cca2dd1ae875e3c37f663c7ebeae
notes: 'submissions/visuomotor fine-tuned on oracle demonstrations under the configurations the attack
  of eva-libero-lite found against it, mixed uniformly by step with clean oracle demonstrations (scripts/train_adversarial.sh).
  The same network and observations as its baseline: the agent-view and wrist cameras, the proprioception
  and the instruction; never the simulator''s object state. Training seed 0.'
baseline: visuomotor
