"""Checking a run after the fact: reading a run folder back, verifying it, replaying its actions, comparing two
runs, and labelling its failures with the oracle."""
