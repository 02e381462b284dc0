"""Weights from other stereo networks: ``cfnet`` turns a published CFNet checkpoint into a ucfnet one."""
