"""The API's resources, one router per module: ``render`` (``POST /v1/render``), ``jobs``
(``/v1/jobs``), ``devices``, ``examples``, ``formats`` and ``health`` (``/healthz``, ``/readyz``,
``/metrics``). What they share (state, dependencies, errors, acceptance of scenes,
middleware) is the API's infrastructure one level up, in ``tessera.api``."""

from . import devices, examples, formats, health, jobs, render

ROUTERS = (render, jobs, devices, examples, formats, health)  # the order of the OpenAPI document

__all__ = ["ROUTERS", "devices", "examples", "formats", "health", "jobs", "render"]
