"""The API's resources, one router per module: ``render`` (``POST /v1/render``), ``jobs``
(``/v1/jobs``), ``usage`` (``GET /v1/usage``), ``webhooks`` (``GET /v1/webhooks/secret``), ``estimate`` (``POST /v1/estimate``), ``assets`` (``/v1/assets``), ``devices``,
``limits`` (``GET /v1/limits``), ``examples``, ``formats`` (``GET /v1/formats``) and ``health``
(``/healthz``, ``/readyz``, ``/metrics``). What they share (state, dependencies, errors,
acceptance of scenes, middleware) is the API's infrastructure one level up, in ``tessera.api``."""

from . import (
    assets,
    devices,
    estimate,
    examples,
    formats,
    health,
    jobs,
    limits,
    render,
    usage,
    webhooks,
)

ROUTERS = (
    render,
    jobs,
    usage,
    webhooks,
    estimate,
    assets,
    devices,
    limits,
    examples,
    formats,
    health,
)  # OpenAPI order

__all__ = [
    "ROUTERS",
    "assets",
    "devices",
    "estimate",
    "examples",
    "formats",
    "health",
    "jobs",
    "limits",
    "render",
    "usage",
    "webhooks",
]
