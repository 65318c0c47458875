"""Package list for setuptools (the rest of the metadata is in pyproject.toml).

``packages.find`` in pyproject.toml can only walk one tree (service/), but three packages
are mapped from elsewhere by ``tool.setuptools.package-dir``: tessera.kernels (kernels/),
tessera_client (clients/tessera_client/) and tessera.web (clients/web/). They are named here,
after everything found under service/ (namespace packages included, as ``find`` did).
"""

from setuptools import find_namespace_packages, setup

setup(
    packages=[
        *find_namespace_packages("service", include=["tessera", "tessera.*"]),
        "tessera.kernels",
        "tessera_client",
        "tessera.web",
    ]
)
