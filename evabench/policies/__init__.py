"""Policies shipped with evabench.

Reference policies: `oracle` (the privileged scripted expert) and `visuomotor` (learned here, from pixels).
Clients for policies served elsewhere: `remote` (openpi's websocket protocol, and `evabench serve`),
`vlaeval` (vla-eval's model servers) and `deploy` (OpenVLA-style HTTP deploy servers).
docs/submit-your-policy.md shows each route.
"""
