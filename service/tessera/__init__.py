"""Tessera: a ray-tracing render service on OpenCL."""

__version__ = "0.1.0"
