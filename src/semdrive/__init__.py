"""semdrive: accurate and human-like end-to-end driving from cameras and semantic maps."""

__version__ = "0.1.0"
