"""The API's resources, one router per module: ``render`` (``POST /v1/render``), ``jobs``
(``/v1/jobs``), ``assets`` (``/v1/assets``), ``devices``, ``examples`` and ``health`` (``/healthz``, ``/readyz``,
``/metrics``). What they share (state, dependencies, errors, acceptance of scenes,
middleware) is the API's infrastructure one level up, in ``tessera.api``."""

from . import assets, devices, examples, health, jobs, render

ROUTERS = (render, jobs, assets, devices, examples, health)  # the order of the OpenAPI document

__all__ = ["ROUTERS", "assets", "devices", "examples", "health", "jobs", "render"]
