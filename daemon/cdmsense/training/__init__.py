"""Offline training of the calibration network (the optional ``train`` extra brings PyTorch).

Only :mod:`~cdmsense.training.network`, :mod:`~cdmsense.training.train` and the export import
torch, and only when called; datasets, metrics, baselines and evaluation are numpy and ONNX
Runtime, so ``cdmsense evaluate`` works without the extra.
"""
