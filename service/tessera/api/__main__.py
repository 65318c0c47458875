"""``python -m tessera.api``: serve with settings from the environment."""

from .server import serve

serve()
