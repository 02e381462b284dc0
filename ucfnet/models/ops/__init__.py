"""Fast CPU kernels, fenced off from the networks (see README.md beside this file)."""
