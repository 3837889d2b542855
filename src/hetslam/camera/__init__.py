from hetslam.camera.pinhole import PinholeCamera

__all__ = ["PinholeCamera"]
