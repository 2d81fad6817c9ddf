"""Vision: marker segmentation, sub-pixel centroids, checkerboard calibration and the tool frame.

Pure image processing on arrays, no I/O and no asyncio; :mod:`cdmsense.camera` feeds it frames.
"""
