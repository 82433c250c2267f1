"""Serving a policy over openpi's websocket protocol, and that protocol's messages."""
