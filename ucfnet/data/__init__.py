"""Data layer: file formats, dataset specs, synthetic domains, manifests, torch datasets, the
targets' checks (disparity range, rectification) and the classical matcher they use (SGBM).

Light on purpose: import the module that holds what you need (``ucfnet.data.formats``, …).
"""
