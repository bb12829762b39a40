"""Perception backends (leaves of the dependency graph: they know nothing of stages or Ray).

- ``config``: their typed options (pydantic only, so a job file can name them cheaply).
- ``models``: the embedded MediaPipe model files (Apache-2.0): pull, verify, locate.
- ``mediapipe``: body (33) + hand (2 x 21) keypoints and the person mask over video frames, run
  with ``ai-edge-litert`` (``MediaPipeKeypoints``, ``keypoints_from_video``).
"""
