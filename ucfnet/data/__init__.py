"""Data layer: file formats, dataset specs, synthetic domains, manifests, torch datasets.

Light on purpose: import the module that holds what you need (``ucfnet.data.formats``, …).
"""
