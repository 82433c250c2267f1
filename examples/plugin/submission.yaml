name: plugin
display_name: Example in-process plugin
authors: [Your Name]
license: MIT
links: {code: "https://example.org/your-policy"}
policy:
  entry: policy.py:ExamplePolicy
  kwargs: {drop: 0.10}
  call_timeout: 10
observes:
  cameras:
    - {name: agentview, height: 128, width: 128}
  proprio: true
privileged: false
notes: A template, not a model; it solves no task.
