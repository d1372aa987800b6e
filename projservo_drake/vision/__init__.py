"""Image processing of the rendered sensor: marker detection (numpy/OpenCV, no Drake)."""

from projservo_drake.vision.detector import MarkerPalette, detect_markers, sphere_centre_from_blob

__all__ = ["MarkerPalette", "detect_markers", "sphere_centre_from_blob"]
