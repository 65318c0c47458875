"""Package list for setuptools (the rest of the metadata is in pyproject.toml).

``packages.find`` in pyproject.toml can only walk one tree (service/), but three packages
are mapped from elsewhere by ``tool.setuptools.package-dir``: tessera.kernels (kernels/),
tessera_client (clients/tessera_client/) and tessera.web (clients/web/). They are named here,
after everything found under service/ (namespace packages included, as ``find`` did); each
folder of kernels/ is a package too (tessera.kernels.common, ...: Python can import a folder,
so setuptools warns about any it is not told of), with its .cl files as package data
(pyproject.toml, which a test keeps in step with these folders).
"""

import warnings

from setuptools import find_namespace_packages, setup
from setuptools.warnings import InformationOnly

# An editable install of mapped folders goes through setuptools' meta path finder, which
# says so every time ("Editable installation. Please be careful with folders in your working
# directory with the same name as your package"): information, not a fault (no folder named
# tessera or tessera_client sits at the top of this repository), that pip 26 prints as a
# warning. Real warnings still show.
warnings.filterwarnings("ignore", category=InformationOnly)

setup(
    packages=[
        *find_namespace_packages("service", include=["tessera", "tessera.*"]),
        "tessera.kernels",
        *(f"tessera.kernels.{p}" for p in find_namespace_packages("kernels")),
        "tessera_client",
        "tessera.web",
    ]
)
