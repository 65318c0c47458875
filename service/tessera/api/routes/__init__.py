"""The API's resources, one router per module: ``render`` (``POST /v1/render``), ``jobs``
(``/v1/jobs``), ``devices``, ``limits`` (``GET /v1/limits``), ``examples`` and ``health`` (``/healthz``, ``/readyz``,
``/metrics``). What they share (state, dependencies, errors, acceptance of scenes,
middleware) is the API's infrastructure one level up, in ``tessera.api``."""

from . import devices, estimate, examples, health, jobs, limits, render

ROUTERS = (render, jobs, estimate, devices, limits, examples, health)  # the order of the OpenAPI document

__all__ = ["ROUTERS", "devices", "estimate", "examples", "health", "jobs", "limits", "render"]
