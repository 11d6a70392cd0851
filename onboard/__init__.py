"""The sensing UAV's flight software. It reaches the world only through its three ports (SDR, MAVLink, GCS)."""

__version__ = "0.1.0"
