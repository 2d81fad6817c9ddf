"""Camera: frame sources behind one interface, and the task that turns frames into observations.

Sources (OpenCV capture, image-folder replay, the twin's renderer, RealSense) implement
:class:`cdmsense.camera.source.FrameSource`; :class:`cdmsense.camera.task.CameraTask` runs any of
them with any analyser (the vision pipeline) and never asks which one it has.
"""
